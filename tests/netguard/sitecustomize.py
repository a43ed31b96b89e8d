"""On PYTHONPATH for every Python process the tests start (tests/conftest.py puts it there):
the off-host guard of netguard.py, installed before anything else runs."""

import netguard

netguard.install()
