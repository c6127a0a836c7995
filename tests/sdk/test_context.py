"""The SDK glue's guard: it patches SDK 2.10.1's private internals, so any other SDK is refused."""

from __future__ import annotations

import importlib

import cogment
import cogment.context
import pytest

import mtasp.sdk.context as sdk_context
from mtasp.errors import UserError


def test_another_sdk_version_is_refused_with_a_clear_error(monkeypatch):
    monkeypatch.setattr(cogment, "__version__", "2.11.0")
    with pytest.raises(UserError, match=r"cogment SDK 2\.11\.0 is installed, but MT-ASP patches private "
                                        r"internals of 2\.10\.1 .*pip install --no-deps "
                                        r"--ignore-requires-python cogment==2\.10\.1"):
        importlib.reload(sdk_context)
    monkeypatch.undo()
    importlib.reload(sdk_context)


def test_the_supported_sdk_is_patched_to_bind_the_configured_host():
    assert cogment.__version__ == sdk_context.SUPPORTED_SDK == "2.10.1"
    assert cogment.context._make_server is sdk_context._make_bound_server
