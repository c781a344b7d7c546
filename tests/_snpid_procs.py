"""Moved: the process machinery is snpid's pytest plugin, ``snpid.cli.testing`` (fixtures
``snpid_procs``, ``snpid_clients``, ``snpid_bench``; ``procs``/``clients`` in conftest.py).
Kept so a test written against this module still imports; new tests import the plugin."""

from snpid.cli.testing import *  # noqa: F403
from snpid.cli.testing import KEYS, __all__  # noqa: F401

from conftest import clients, procs  # noqa: F401 - fixtures
