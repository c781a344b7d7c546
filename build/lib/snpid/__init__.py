"""snpid: EKF-SNPID and its baselines driving an emulated youBot base over Eclipse Zenoh.

The installed package is this repository's four top folders under one name:

``snpid.protocol``
    The contract: key expressions, versioned msgpack messages, session configuration and the
    robot's geometry and mecanum Jacobian.
``snpid.service``
    The controller: per-axis controllers, the control loop, scenarios, metrics, results and the
    Zenoh/Rerun shells.
``snpid.plant_sim``
    The emulated youBot base: kinematic model, driver semantics, impairment model and its shell.
``snpid.cli``
    The bench: the ``snpid`` command, process launch, the in-process harness, sweeps.
"""

from __future__ import annotations

from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("snpid")
except _metadata.PackageNotFoundError:  # pragma: no cover - running from a bare checkout
    __version__ = "0+unknown"

__all__ = ["__version__"]
