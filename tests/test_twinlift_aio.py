"""twinlift.aio: the event loop by TWINLIFT_EVENT_LOOP, the standard one as the fallback."""

from __future__ import annotations

import asyncio
import importlib.util

import pytest

from twinlift import aio

HAVE_UVLOOP = importlib.util.find_spec("uvloop") is not None


async def _loop_module() -> str:
    return type(asyncio.get_running_loop()).__module__


def test_asyncio_forced(monkeypatch):
    monkeypatch.setenv(aio.EVENT_LOOP_ENV, "asyncio")
    assert aio.event_loop_kind() == "asyncio"
    assert aio.run(_loop_module()).startswith("asyncio")


@pytest.mark.skipif(not HAVE_UVLOOP, reason="uvloop not installed")
def test_auto_takes_uvloop_when_installed(monkeypatch):
    monkeypatch.delenv(aio.EVENT_LOOP_ENV, raising=False)
    assert aio.event_loop_kind() == "uvloop"
    assert aio.run(_loop_module()).startswith("uvloop")


def test_missing_uvloop_falls_back_with_a_warning(monkeypatch, capsys):
    import builtins

    real_import = builtins.__import__

    def no_uvloop(name, *a, **kw):
        if name == "uvloop":
            raise ImportError("no uvloop")
        return real_import(name, *a, **kw)

    monkeypatch.setattr(builtins, "__import__", no_uvloop)
    monkeypatch.setenv(aio.EVENT_LOOP_ENV, "uvloop")
    assert aio.event_loop_kind() == "asyncio"
    assert "not installed" in capsys.readouterr().err
    monkeypatch.setenv(aio.EVENT_LOOP_ENV, "auto")
    assert aio.event_loop_kind() == "asyncio"
    assert capsys.readouterr().err == ""
    assert aio.run(_loop_module()).startswith("asyncio")
