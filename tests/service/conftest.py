"""Fixtures of the service tests; the parts themselves are in service_parts.py."""

from __future__ import annotations

import pytest


@pytest.fixture
def known_type():
    from appliance.catalogue import load_catalogue

    return next(iter(load_catalogue())).code
