"""Security (issues 7 and 18): what the processes expose by default, and TLS + access control for a rig.

1. By default the plant and the controller listen on loopback only and open no UDP socket
   (so no multicast scouting can be sent): checked on the sockets the real processes hold.
2. The example configs in docs/security/ (TLS with mutual authentication on the plant,
   access control by certificate common name) are run as documented, on loopback, with
   certificates made at test time by docs/security/make-test-certs.sh: the controller with
   its certificate runs normally; a client without a certificate, with a certificate from
   another CA, or speaking plain TCP gets nothing and commands nothing; an observer with a
   valid certificate but another name receives odometry and status but cannot command or
   reset the plant. Every refusal and denial is counted in the plant's status.
3. Only the plant can be the plant (issue 18): a plant holding the observer's or the
   controller's key, or a server certificate for another address, is refused by the
   documented controller config with the reason in its results; the same controller then
   accepts the real plant. A controller holding an observer's key fails (its commands would
   be dropped) instead of reporting ok.
4. ``snpid security config --robot X`` writes configs that work end to end for robot X;
   ``snpid security check`` tells a certificate fit for its role; make-test-certs.sh fails
   loudly; Zenoh's log lines are parsed into the counters (lines recorded from 1.10.2).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path

import psutil
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from snpid.cli.testing import KEYS, Client, command, controller_cmd, plant_cmd, snpid_cmd, wait_for
from conftest import REPO_ROOT

pytestmark = pytest.mark.integration

DOCS = REPO_ROOT / "docs" / "security"
HANG = 20.0


def sockets(pid: int) -> list:
    proc = psutil.Process(pid)
    return proc.net_connections(kind="inet") if hasattr(proc, "net_connections") else proc.connections(kind="inet")


def assert_loopback_only(pid: int, name: str) -> list:
    conns = sockets(pid)
    for c in conns:
        assert c.type == socket.SOCK_STREAM, f"{name} holds a non-TCP socket: {c}"  # no UDP at all: nothing can scout
        assert c.laddr.ip == "127.0.0.1", f"{name} bound beyond loopback: {c}"
        if c.raddr:
            assert c.raddr.ip == "127.0.0.1", f"{name} connected beyond loopback: {c}"
        assert c.laddr.port != 7446, f"{name} holds Zenoh's multicast scouting port: {c}"
    return conns


# ----------------------------------------------------------------------------- defaults
def test_default_processes_listen_on_loopback_only_and_never_scout(procs, clients, free_ports) -> None:
    port, listen = free_ports(2)
    plant = procs.start("plant", plant_cmd(port))
    ctrl = procs.start("controller", controller_cmd(port, "--duration", "3", "--listen-port", str(listen)))
    client = clients(port)
    wait_for(lambda: (lambda s: s and s["counters"]["applied"] >= 5)(client.status(timeout=1.0)), HANG, "the run", procs)
    seen = {}
    for name, proc in (("plant", plant), ("controller", ctrl)):
        conns = assert_loopback_only(proc.pid, name)
        seen[name] = sorted({(c.status, c.laddr.port) for c in conns if c.status == psutil.CONN_LISTEN})
    assert seen["plant"] == [(psutil.CONN_LISTEN, port)], seen
    assert seen["controller"] == [(psutil.CONN_LISTEN, listen)], seen
    # the run itself is not this test's subject (its commands were applied above): on a busy
    # machine a 3 s run may end `failed` by the loop's verdict (deadlines missed), never otherwise
    code = ctrl.wait(HANG)
    assert code == 0 or (code == 1 and "run failed: the loop was open" in ctrl.stderr()), ctrl.stderr()


# ----------------------------------------------------------------------------- TLS + access control
needs_openssl = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command line to make test certificates")


def render(name: str, dest: Path, port: int, source: Path = DOCS, out_name: str | None = None) -> Path:
    """The documented config with the test's port instead of 7447 (paths stay relative: certs/...)."""
    text = (source / name).read_text()
    assert "127.0.0.1:7447" in text
    out = dest / (out_name or name)
    out.write_text(text.replace("127.0.0.1:7447", f"127.0.0.1:{port}"))
    return out


def make_certs(where: Path, san: str | None = None) -> None:
    """docs/security/make-test-certs.sh WHERE [SAN] (reuses a CA already in WHERE)."""
    argv = ["bash", str(DOCS / "make-test-certs.sh"), str(where)] + ([san] if san else [])
    done = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr


def issue(certs: Path, name: str, common_name: str, eku: str, san: str | None = None) -> None:
    """One more leaf from the test CA in ``certs`` (what a careless site CA might issue)."""
    ext = certs / f"{name}.ext"
    ext.write_text(f"basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage={eku}\n" + (f"subjectAltName={san}\n" if san else ""))
    for argv in (
        ["openssl", "req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj", f"/CN={common_name}"],
        ["openssl", "x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-set_serial", "0x5eed", "-days", "1", "-out", f"{name}.pem", "-extfile", ext.name],
    ):
        subprocess.run(argv, cwd=certs, check=True, capture_output=True, timeout=60)
    os.chmod(certs / f"{name}.key", 0o600)


def security_cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    """``snpid security ...`` as a process, as a lab would run it."""
    return subprocess.run(snpid_cmd("security", *args), cwd=cwd, capture_output=True, text=True, timeout=60)


def security_app(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    """``snpid security ...`` in this process (the same typer app; a process costs ~1.5 s of imports)."""
    from typer.testing import CliRunner

    from snpid.cli.app import app

    old = Path.cwd()
    os.chdir(cwd)
    try:
        r = CliRunner().invoke(app, ["security", *args])
    finally:
        os.chdir(old)
    return subprocess.CompletedProcess(args, r.exit_code, r.stdout, r.stderr)


def client_config(port: int, certs: Path, cert: str | None, proto: str = "tls", ca: Path | None = None) -> zenoh.Config:
    tls = {"root_ca_certificate": str(ca or certs / "ca.pem")}
    if cert is not None:
        tls.update(connect_private_key=str(certs / f"{cert}.key"), connect_certificate=str(certs / f"{cert}.pem"), enable_mtls=True)
    conf = {
        "mode": "peer",
        "connect": {"endpoints": [f"{proto}/127.0.0.1:{port}"]},
        "listen": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tls": tls}},
    }
    return zenoh.Config.from_json5(json.dumps(conf))


def reasons(counter: dict[str, int], *words: str) -> int:
    """How many counted events have a reason containing every word."""
    return sum(n for reason, n in counter.items() if all(w in reason for w in words))


@needs_openssl
def test_tls_mtls_and_access_control_reject_clients_without_the_right_credentials(procs, free_port, tmp_path, monkeypatch) -> None:
    certs, rogue = tmp_path / "certs", tmp_path / "rogue"
    for where in (certs, rogue):  # two independent CAs: 'rogue' has a controller certificate the plant must not trust
        make_certs(where)
    issue(certs, "stranger", "snpid-stranger", "clientAuth")  # our CA, a name the plant's ACL does not know
    render("plant.json5", tmp_path, free_port)
    render("controller.json5", tmp_path, free_port)
    status_out = tmp_path / "plant-status.json"
    plant = procs.start("plant", plant_cmd(free_port, "--zenoh-config", "plant.json5", "--status-out", str(status_out)), cwd=tmp_path)

    # observer first: a valid certificate of the right CA; its name is only allowed to watch
    monkeypatch.chdir(tmp_path)  # the documented observer config, with its relative certs/ paths
    observer = Client.open(config=zenoh.Config.from_file(str(render("observer.json5", tmp_path, free_port))))
    intruders = {
        "no certificate": Client.open(config=client_config(free_port, certs, None)),
        "certificate and CA from another PKI": Client.open(config=client_config(free_port, rogue, "controller")),
        "certificate from another CA": Client.open(config=client_config(free_port, rogue, "controller", ca=certs / "ca.pem")),
        "trusts another CA": Client.open(config=client_config(free_port, rogue, None)),
        "plain tcp": Client.open(config=client_config(free_port, certs, None, proto="tcp")),
        "a name the ACL does not know": Client.open(config=client_config(free_port, certs, "stranger")),
    }
    try:
        wait_for(observer.plant_alive.is_set, HANG, "the observer to see the TLS plant", procs)
        assert_loopback_only(plant.pid, "plant")
        wait_for(lambda: observer.odom_count() >= 5, HANG, "odometry at the observer", procs)
        st0 = observer.status()
        assert st0 is not None, "the observer may query status"
        # everyone tries to command and reset the plant
        for i, who in enumerate([observer, *intruders.values()]):
            for k in range(5):
                who.put(KEYS.wheel_cmd, command(10**12 + 10 * i + k, (5.0, 5.0, 5.0, 5.0)))
        assert observer.query(KEYS.reset, timeout=1.0) is None  # denied: no reply
        time.sleep(1.0)  # give the intruders' sessions every chance
        for name, who in intruders.items():
            assert not who.plant_alive.is_set(), f"{name}: saw the plant's liveliness token"
            assert who.odom_count() == 0, f"{name}: received odometry"
            assert who.status(timeout=0.5) is None, f"{name}: got a status reply"
        st1 = observer.status()
        assert st1["counters"]["received"] == 0 and st1["last_command"] is None, st1["counters"]
        assert st1["counters"]["resets"] == 0 and st1["node"]["counters"].get("reset_queries", 0) == 0
        assert st1["setpoints"] == [0.0] * 4
        # every refusal and denial is counted in the plant's status (issue 18), with its reason
        expected = ("no client certificate", "not from the CA", "refused our certificate", "does not speak TLS")

        def counted(s: dict) -> dict | None:  # each intruder keeps redialling: wait until every kind has been seen once
            return s if s["acl_unmatched_peers"] >= 1 and all(reasons(s["tls_refused_by_reason"], r) >= 1 for r in expected) else None

        sec = wait_for(lambda: counted(observer.status()["node"]["security"]), HANG, "every kind of refusal counted", procs)
        assert sec["log_capture"] is True and sec["access_control"] is True
        by = sec["tls_refused_by_reason"]
        assert reasons(by, "no client certificate") >= 1, by  # no certificate
        assert reasons(by, "not from the CA") >= 1, by  # a certificate from another CA, checked by the plant
        assert reasons(by, "refused our certificate") >= 1, by  # clients that do not trust our CA refuse the plant's
        assert reasons(by, "does not speak TLS") >= 1, by  # plain tcp
        assert sec["tls_accepted"].get("snpid-observer", 0) >= 1 and sec["tls_accepted"].get("snpid-stranger", 0) >= 1, sec["tls_accepted"]
        denied = sec["acl_denied_by_peer"]
        assert any("wheel_cmd" in what for what in denied.get("snpid-observer", {})), denied  # it is never told of the command subscriber
        assert sec["acl_denied"] == sum(sum(d.values()) for d in denied.values()) > 0
    finally:
        for who in [observer, *intruders.values()]:
            who.close()
    assert "refused a TLS connection" in plant.stderr() and "matched no access-control subject" in plant.stderr()  # seen in its log, too

    # the controller with its certificate runs normally over TLS
    out = tmp_path / "c.json"
    ctrl = procs.start("controller", controller_cmd(free_port, "--zenoh-config", "controller.json5", "--duration", "2", "--out", str(out)), cwd=tmp_path)
    conns = wait_for(lambda: [c for c in sockets(ctrl.pid) if c.status == psutil.CONN_ESTABLISHED], HANG, "the controller's TLS link", procs)
    assert all(c.raddr.port == free_port for c in conns)
    assert not [c for c in assert_loopback_only(ctrl.pid, "controller") if c.status == psutil.CONN_LISTEN]  # listen: [] in its config
    assert ctrl.wait(HANG) == 0, procs.stderr_of_all()
    res = json.loads(out.read_text())
    assert res["status"] == "ok"
    plant_counters = res["counters"]["plant"]
    assert plant_counters["applied"] >= 20 and plant_counters["stale"] == 0
    ticks = res["counters"]["controller"]["ticks"]
    assert plant_counters["received"] in (ticks, ticks + 1)  # only the controller's commands (+ its zero command on exit)
    assert res["metrics"]["rms"]["theta"] is not None
    csec = res["counters"]["controller"]["security"]
    assert csec["log_capture"] is True and csec["dials"][f"tls/127.0.0.1:{free_port}"]["connected"] >= 1 and csec["acl_denied"] == 0, csec
    plant.signal(signal.SIGTERM)
    assert plant.wait(HANG) == 0
    final = json.loads(status_out.read_text())
    assert final["counters"]["received"] == ticks + 1 and final["counters"]["rejected_total"] == 0
    assert final["node"]["security"]["tls_accepted"].get("snpid-controller", 0) >= 1


# ----------------------------------------------------------------------------- only the plant can be the plant
@needs_openssl
def test_a_plant_holding_a_client_key_or_another_hosts_certificate_is_refused_and_the_real_plant_accepted(procs, free_ports, tmp_path) -> None:
    """The documented controller config refuses every impostor with the reason in its results;
    the same controller process then accepts the real plant on the same address and runs ok."""
    certs, other = tmp_path / "certs", tmp_path / "other-robot"
    make_certs(certs)
    other.mkdir()
    for f in ("ca.pem", "ca.key"):
        shutil.copy(certs / f, other / f)
    make_certs(other, "IP:10.9.9.9")  # the same CA's server certificate for another robot's address
    ports = dict(zip(("observer", "controller", "other-robot"), free_ports(3)))
    impostors = {}
    for who, port in ports.items():
        pem = f"{'other-robot' if who == 'other-robot' else 'certs'}/{'plant' if who == 'other-robot' else who}"
        made = security_cli("config", "--role", "plant", "--listen", f"tls/127.0.0.1:{port}", "--cert", f"{pem}.pem", "--key", f"{pem}.key", "--out", f"fake-{who}.json5", cwd=tmp_path)
        assert made.returncode == 0, made.stderr
        render("controller.json5", tmp_path, port, out_name=f"controller-{who}.json5")
        impostors[who] = procs.start(f"fake-plant-{who}", plant_cmd(port, "--zenoh-config", f"fake-{who}.json5", "--status-out", str(tmp_path / f"fake-{who}.json")), cwd=tmp_path)
    for who, fake in impostors.items():  # listening before any controller dials: a dial that finds nothing there is another failure
        wait_for(lambda: " ready (" in fake.stderr(), HANG, f"the {who} impostor listening", procs)
    results = {who: tmp_path / f"c-{who}.json" for who in ports}
    ctrls = {}
    for who, port in ports.items():
        timeout = "30s" if who == "observer" else "4s"  # the first waits for the real plant, after its impostor
        argv = controller_cmd(port, "--zenoh-config", f"controller-{who}.json5", "--duration", "1.5", "--startup-timeout", timeout, "--out", str(results[who]))
        if who == "observer":  # Zenoh's own lines on request (RUST_LOG), stdout still exactly the results
            procs.env = {**procs.env, "RUST_LOG": "zenoh::net::runtime::orchestrator=debug"}
            argv.append("--json")
        ctrls[who] = procs.start(f"controller-{who}", argv, cwd=tmp_path)
        procs.env = {k: v for k, v in procs.env.items() if k != "RUST_LOG"}

    # every impostor sees its handshakes refused (the controller refuses its certificate)...
    for who, fake in impostors.items():
        wait_for(lambda: "refused a TLS connection" in fake.stderr(), HANG, f"the {who} impostor refused", procs)
    # ...so the observer-key impostor is replaced by the real plant on the same address
    fake = impostors["observer"]
    fake.signal(signal.SIGTERM)
    assert fake.wait(HANG) == 0
    render("plant.json5", tmp_path, ports["observer"], out_name="real-plant.json5")
    real = procs.start("real-plant", plant_cmd(ports["observer"], "--zenoh-config", "real-plant.json5"), cwd=tmp_path)

    expected = {
        "observer": "not a server certificate",
        "controller": "not a server certificate",
        "other-robot": "does not name the address dialled",
    }
    for who in ("controller", "other-robot"):
        assert ctrls[who].wait(HANG) == 1, ctrls[who].stderr()
        res = json.loads(results[who].read_text())
        assert res["status"] == "failed"
        reason = res["reason"]
        assert reason.startswith("no plant found") and f"tls/127.0.0.1:{ports[who]}" in reason and expected[who] in reason and "[from controller-" in reason, reason
        assert "7447" not in reason, reason  # the endpoint actually dialled, not the default
        sec = res["counters"]["controller"]["security"]
        assert sec["connect_failed"] >= 1 and reasons(sec["connect_failed_by_reason"], expected[who]) == sec["connect_failed"], sec
    ctrl = ctrls["observer"]
    assert ctrl.wait(HANG + 30) == 0, procs.stderr_of_all()
    res = ctrl.json_stdout()
    assert res["status"] == "ok" and res["counters"]["plant"]["applied"] >= 10
    dial = res["counters"]["controller"]["security"]["dials"][f"tls/127.0.0.1:{ports['observer']}"]
    assert dial["failed"] >= 1 and dial["connected"] == 1, dial  # refused the impostor, then took the real plant
    assert "Unable to connect to configured peer" in ctrl.stderr() and "extended key usage" in ctrl.stderr()  # RUST_LOG's lines on stderr
    for who, fake in impostors.items():
        fake.signal(signal.SIGTERM)
        assert fake.wait(HANG) == 0
        st = json.loads((tmp_path / f"fake-{who}.json").read_text())
        assert st["counters"]["received"] == 0, (who, st["counters"])  # not one command reached an impostor
        assert st["node"]["security"]["tls_refused"] >= 1 and reasons(st["node"]["security"]["tls_refused_by_reason"], "refused our certificate") >= 1
    real.signal(signal.SIGTERM)
    assert real.wait(HANG) == 0


@needs_openssl
def test_a_controller_holding_an_observer_key_fails_instead_of_reporting_ok(procs, free_port, tmp_path) -> None:
    make_certs(tmp_path / "certs")
    render("plant.json5", tmp_path, free_port)
    ctl = render("controller.json5", tmp_path, free_port, out_name="watcher.json5")
    ctl.write_text(ctl.read_text().replace("certs/controller.", "certs/observer."))
    procs.start("plant", plant_cmd(free_port, "--zenoh-config", "plant.json5"), cwd=tmp_path)
    out = tmp_path / "c.json"
    ctrl = procs.start("controller", controller_cmd(free_port, "--zenoh-config", "watcher.json5", "--duration", "1", "--startup-timeout", "5s", "--out", str(out)), cwd=tmp_path)
    assert ctrl.wait(HANG) == 1, ctrl.stderr()
    res = json.loads(out.read_text())
    assert res["status"] == "failed" and "nothing takes our commands" in res["reason"] and KEYS.wheel_cmd in res["reason"], res["reason"]


# ----------------------------------------------------------------------------- a rig's configs, generated
@needs_openssl
def test_generated_configs_work_end_to_end_for_another_robot_id(procs, free_port, tmp_path) -> None:
    make_certs(tmp_path / "certs")
    for role, flag in (("plant", "--listen"), ("controller", "--connect")):
        made = security_cli("config", "--role", role, "--robot", "lab-7", flag, f"tls/127.0.0.1:{free_port}", "--out", f"{role}.json5", cwd=tmp_path)
        assert made.returncode == 0, made.stderr
        assert "youbot" not in (tmp_path / f"{role}.json5").read_text()
    status_out = tmp_path / "plant.json"
    plant = procs.start("plant", plant_cmd(free_port, "--robot", "lab-7", "--zenoh-config", "plant.json5", "--status-out", str(status_out)), cwd=tmp_path)
    out = tmp_path / "c.json"
    ctrl = procs.start("controller", controller_cmd(free_port, "--robot", "lab-7", "--zenoh-config", "controller.json5", "--duration", "1.5", "--out", str(out)), cwd=tmp_path)
    code = ctrl.wait(HANG)
    res = json.loads(out.read_text())
    # end to end: commands applied, odometry received, nothing denied; whether a 1.5 s run on a
    # busy machine also kept its loop closed is the verdict's business (it says why when not)
    assert code == 0 or (code == 1 and res["reason"].startswith("the loop was open")), procs.stderr_of_all()
    assert res["counters"]["plant"]["applied"] >= 10 and res["counters"]["controller"]["odom_received"] >= 1
    assert res["counters"]["controller"]["security"]["acl_denied"] == 0
    plant.signal(signal.SIGTERM)
    assert plant.wait(HANG) == 0
    final = json.loads(status_out.read_text())
    assert final["robot"] == "lab-7" and final["node"]["security"]["acl_denied"] == 0, final["node"]["security"]


def test_the_documented_configs_are_what_snpid_security_config_writes() -> None:
    from snpid.cli.security import RoleConfig, render as render_role

    for role in ("plant", "controller", "observer"):
        assert (DOCS / f"{role}.json5").read_text() == render_role(RoleConfig(role=role)), f"docs/security/{role}.json5: regenerate with `snpid security config --role {role} --out ... --force`"


@settings(max_examples=40, deadline=None)
@given(robot=st.from_regex(r"[A-Za-z0-9_\-]{1,20}", fullmatch=True), role=st.sampled_from(["plant", "controller", "observer"]))
def test_the_access_control_is_written_for_the_robot_in_use(robot: str, role: str) -> None:
    from snpid.cli.security import RoleConfig, render as render_role

    conf = zenoh.Config.from_json5(render_role(RoleConfig(role=role, robot=robot)))
    acl = json.loads(conf.get_json("access_control"))
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    exprs = [e for rule in acl["rules"] for e in rule["key_exprs"]]
    assert exprs and all(e.startswith(f"snpid/{robot}/") for e in exprs), exprs
    assert json.loads(conf.get_json("transport/link/protocols")) == ["tls"]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    if role == "plant":
        assert json.loads(conf.get_json("transport/link/tls/enable_mtls")) is True
    else:
        assert json.loads(conf.get_json("transport/link/tls/verify_name_on_connect")) is True
        assert json.loads(conf.get_json("listen/endpoints")) == []


def test_snpid_security_config_refuses_bad_values_in_one_line(tmp_path) -> None:
    existing = tmp_path / "plant.json5"
    existing.write_text("keep me")
    cases = [
        (["--role", "plant", "--robot", "a/b"], "--robot"),
        (["--role", "plant", "--listen", "tcp/127.0.0.1:7447"], "not a TLS endpoint"),
        (["--role", "controller", "--connect", "tls/127.0.0.1:99999"], "not a TLS endpoint"),
        (["--role", "controller", "--listen", "tls/127.0.0.1:7447"], "--listen is for the plant"),
        (["--role", "plant", "--controller-name", "x", "--observer-name", "x"], "both controller and observer"),
        (["--role", "plant", "--out", str(existing)], "exists"),
    ]
    for args, words in cases:
        done = security_app("config", *args, cwd=tmp_path)
        assert done.returncode == 2, (args, done.stdout, done.stderr)
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("snpid: error:") and words in lines[0], (args, done.stderr)
    assert existing.read_text() == "keep me"
    done = security_app("config", "--role", "plant", "--out", str(existing), "--force", cwd=tmp_path)
    assert done.returncode == 0 and existing.read_text().startswith("// The plant")
    bad_choice = security_cli("config", "--role", "robot", cwd=tmp_path)  # typer's own usage error, through snpid's main
    assert bad_choice.returncode == 2 and len(bad_choice.stderr.strip().splitlines()) == 1 and "robot" in bad_choice.stderr, bad_choice.stderr


# ----------------------------------------------------------------------------- certificates
@needs_openssl
def test_test_certificates_are_made_by_role_and_failures_are_loud(tmp_path) -> None:
    certs = tmp_path / "certs"
    make_certs(certs)

    def verify(name: str, purpose: str) -> bool:
        return subprocess.run(["openssl", "verify", "-CAfile", "ca.pem", "-purpose", purpose, f"{name}.pem"], cwd=certs, capture_output=True, timeout=30).returncode == 0

    assert verify("plant", "sslserver") and not verify("plant", "sslclient")
    for client in ("controller", "observer"):
        assert verify(client, "sslclient") and not verify(client, "sslserver"), client
        san = subprocess.run(["openssl", "x509", "-in", f"{client}.pem", "-noout", "-ext", "subjectAltName"], cwd=certs, capture_output=True, text=True, timeout=30)
        assert "127.0.0.1" not in san.stdout, san.stdout  # only the plant's certificate names the robot
    for key in certs.glob("*.key"):
        assert os.stat(key).st_mode & 0o077 == 0, key

    env = {**os.environ, "SNPID_CERT_DAYS": "0"}
    for argv, env_, words in (
        ([str(tmp_path / "a")], env, "SNPID_CERT_DAYS"),
        ([str(tmp_path / "b"), "IP:1.2.3"], None, "bad ip address"),  # openssl's own error, shown
        ([str(tmp_path / "c"), "192.168.1.20"], None, "SAN must be"),
        ([], None, "usage"),
    ):
        done = subprocess.run(["bash", str(DOCS / "make-test-certs.sh"), *argv], capture_output=True, text=True, env=env_, timeout=60)
        assert done.returncode != 0 and "make-test-certs.sh: error:" in done.stderr and words in done.stderr, (argv, done.stderr)


@needs_openssl
def test_snpid_security_check_tells_a_certificate_fit_for_its_role(tmp_path) -> None:
    certs = tmp_path / "certs"
    make_certs(certs)
    issue(certs, "dual", "snpid-observer", "serverAuth,clientAuth", "IP:127.0.0.1")  # the old script's observer: could pose as the plant

    def check(*args: str) -> subprocess.CompletedProcess:
        return security_app("check", "--ca", "certs/ca.pem", "--warn-days", "1", *args, cwd=tmp_path)  # test certificates live 2 days

    ok = check("--role", "plant", "--cert", "certs/plant.pem", "--key", "certs/plant.key", "--name", "127.0.0.1", "--name", "localhost")
    assert ok.returncode == 0 and "fit for the plant" in ok.stderr, ok.stderr
    wrong_name = check("--role", "plant", "--cert", "certs/plant.pem", "--name", "192.168.1.20")
    assert wrong_name.returncode == 1 and "does not name 192.168.1.20" in wrong_name.stderr, wrong_name.stderr
    assert check("--role", "observer", "--cert", "certs/observer.pem", "--key", "certs/observer.key").returncode == 0
    dual = check("--role", "observer", "--cert", "certs/dual.pem", "--key", "certs/dual.key")
    assert dual.returncode == 1 and "pose as the plant" in dual.stderr, dual.stderr
    mismatch = check("--role", "controller", "--cert", "certs/controller.pem", "--key", "certs/observer.key")
    assert mismatch.returncode == 1 and "does NOT match" in mismatch.stderr, mismatch.stderr
    as_plant = check("--role", "plant", "--cert", "certs/observer.pem", "--name", "127.0.0.1")
    assert as_plant.returncode == 1 and "not a valid server certificate" in as_plant.stderr, as_plant.stderr
    soon = check("--role", "plant", "--cert", "certs/plant.pem", "--name", "127.0.0.1", "--warn-days", "30")  # the last one wins
    assert soon.returncode == 1 and "within 30 days" in soon.stderr  # the test certificates live 2 days


# ----------------------------------------------------------------------------- Zenoh's log, parsed
# Lines as Zenoh 1.10.2 writes them (recorded on this machine, ANSI colours and all).
E = "\x1b[2m2026-12-16T09:28:30.349083Z\x1b[0m "
LINES = {
    "accept": E + "\x1b[34mDEBUG\x1b[0m acc-0 ThreadId(06) \x1b[2mzenoh_link_tls::unicast\x1b[0m\x1b[2m:\x1b[0m Accepted TLS connection on 127.0.0.1:17502: 127.0.0.1:41142. Common Name: snpid-observer.",
    "no cert": "2026-12-16T09:28:30.875287Z  WARN acc-0 ThreadId(06) zenoh_link_tls::unicast: peer sent no certificates. Hint: increase the system open file limit.",
    "alert": "2026-12-16T09:28:31.379242Z  WARN acc-0 ThreadId(06) zenoh_link_tls::unicast: received fatal alert: DecryptError. Hint: increase the system open file limit.",
    "tcp": "2026-12-16T09:28:32.484194Z  WARN acc-0 ThreadId(06) zenoh_link_tls::unicast: received corrupt message of type InvalidContentType. Hint: increase the system open file limit.",
    "dial eku": "2026-12-16T09:23:18.949250Z DEBUG net-0 ThreadId(03) zenoh::net::runtime::orchestrator: Unable to connect to configured peer tls/127.0.0.1:17501! Can not create a new TLS link bound to IpAddress(V4(Ipv4Addr([127, 0, 0, 1]))): invalid peer certificate: certificate does not allow extended key usage for server authentication, allows client authentication at /root/.cargo/git/checkouts/zenoh-9c599d5ef3e0480e/cc83980/io/zenoh-links/zenoh-link-tls/src/unicast.rs:378.. Retry in 100ms.",
    "dial ok": "2026-12-16T09:23:19.949250Z DEBUG net-0 ThreadId(03) zenoh::net::runtime::orchestrator: Successfully connected to configured peer tls/127.0.0.1:17501",
    "caching": "2026-12-16T09:28:30.350000Z TRACE acc-0 ThreadId(05) zenoh::net::routing::interceptor::access_control: ACL (ingress): caching permissions for `snpid/youbot/base/wheel_cmd` ...",
    "evaluating": "2026-12-16T09:28:30.350001Z TRACE acc-0 ThreadId(05) zenoh::net::routing::interceptor::access_control: 8d0c2f8a1b2c3d4e on Interface(lo)+CertCommonName(snpid-observer)+Transport(Tls)+8d0c2f8a1b2c3d4e is unauthorized to Put (ingress) on snpid/youbot/base/wheel_cmd",
    "denied": "2026-12-16T09:28:30.360000Z TRACE  rx-1 ThreadId(10) zenoh::net::routing::interceptor::access_control: 8d0c2f8a1b2c3d4e on Interface(lo)+CertCommonName(snpid-observer)+Transport(Tls)+8d0c2f8a1b2c3d4e is unauthorized to Declare Subscriber (egress) on snpid/youbot/base/wheel_cmd",
    "denied cached": "2026-12-16T09:28:30.370000Z TRACE  rx-1 ThreadId(10) zenoh::net::routing::interceptor::access_control: Using cached result: 8d0c2f8a1b2c3d4e is unauthorized to Put (ingress) on snpid/youbot/base/wheel_cmd",
    "allowed cached": "2026-12-16T09:28:30.380000Z TRACE  rx-1 ThreadId(10) zenoh::net::routing::interceptor::access_control: Using cached result: 1f2e3d4c5b6a7980 is authorized to Put (ingress) on snpid/youbot/base/wheel_cmd",
    "unmatched": "2026-12-16T09:28:30.376000Z  INFO acc-0 ThreadId(05) zenoh::net::routing::interceptor::access_control: 3d54401c9f8e7d6c did not match any configured ACL subject. Default permission `Deny` will be applied on all messages",
}


def test_zenoh_log_lines_become_counters_with_plain_reasons() -> None:
    from snpid.protocol.zenoh_log import ZenohLog

    tap = ZenohLog(user_filter=None, access_control=True)
    tap.echo = None
    for line in LINES.values():
        assert tap.feed(line), line
    assert not tap.feed("plain text someone printed\n") and not tap.feed('{"schema": "snpid.results"}')
    s = tap.status()
    assert s["tls_accepted"] == {"snpid-observer": 1}
    assert s["tls_refused"] == 3
    assert set(s["tls_refused_by_reason"]) == {
        "TLS: no client certificate was presented (the listener requires one: enable_mtls)",
        "TLS: the other side refused our certificate (alert DecryptError)",
        "TLS: the other side does not speak TLS (plain tcp/ to a tls/ port?)",
    }
    dial = s["dials"]["tls/127.0.0.1:17501"]
    assert dial == {"attempts": 2, "failed": 1, "connected": 1, "last_error": "TLS: the peer's certificate is not a server certificate (no serverAuth): a client's key, not the plant's"}
    # the cache evaluation right after "caching permissions" is a policy, not a drop; the rest are drops
    assert s["acl_denied_by_peer"] == {"snpid-observer": {"Declare Subscriber (egress) on snpid/youbot/base/wheel_cmd": 1, "Put (ingress) on snpid/youbot/base/wheel_cmd": 1}}
    assert s["acl_denied"] == 2 and s["acl_unmatched_peers"] == 1


def test_zenoh_log_echoes_only_what_rust_log_asked_for() -> None:
    import io as _io

    from snpid.protocol.zenoh_log import ZenohLog, combined_filter

    tap = ZenohLog(user_filter="warn,zenoh::net::runtime=info")
    tap.echo = _io.StringIO()
    for line in LINES.values():
        tap.feed(line)
    echoed = tap.echo.getvalue()
    assert "peer sent no certificates" in echoed and "Accepted TLS connection" not in echoed and "Unable to connect" not in echoed
    # the counters' targets are added without lowering what the user asked for
    assert combined_filter(None, access_control=False) == "zenoh::net::runtime::orchestrator=debug,zenoh_link_tls=debug"
    assert combined_filter("zenoh=trace", access_control=True) == "zenoh=trace"
    assert combined_filter("info", access_control=True).startswith("info,zenoh::net::runtime::orchestrator=debug,")


@settings(max_examples=300, deadline=None)
@given(line=st.text(max_size=300) | st.sampled_from(list(LINES.values())).map(lambda s: s[: len(s) // 2]))
def test_zenoh_log_never_fails_on_any_line(line: str) -> None:
    from snpid.protocol.zenoh_log import ZenohLog

    tap = ZenohLog(user_filter="trace", access_control=True)
    tap.echo = None
    assert isinstance(tap.feed(line), bool)
    assert isinstance(tap.status(), dict)


def test_the_dial_report_names_the_endpoints_of_the_config_file(tmp_path) -> None:
    from snpid.protocol.zenoh_log import dial_report, endpoint_summary

    conf = render("controller.json5", tmp_path, 7448)
    assert dial_report(conf, ["tcp/127.0.0.1:7447"]) == f"tls/127.0.0.1:7448 [from {conf}]"
    assert dial_report(None, ["tcp/127.0.0.1:7447"]) == "tcp/127.0.0.1:7447"
    assert endpoint_summary(render("plant.json5", tmp_path, 7448)).startswith("tls/127.0.0.1:7448 [from ")
