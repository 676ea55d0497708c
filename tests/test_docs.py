"""The API reference is generated from docstrings: every public module, class and function has one."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import pytest

import momentctl


def _public_modules() -> list[str]:
    names = ["momentctl"]
    for info in pkgutil.walk_packages(momentctl.__path__, "momentctl."):
        if not any(part.startswith("_") for part in info.name.split(".")):
            names.append(info.name)
    return names


def _documented(obj) -> bool:
    """False for a class or function without a docstring of its own (a dataclass's generated
    ``Name(field, ...)`` signature does not count)."""
    if not (inspect.isclass(obj) or inspect.isfunction(obj)):
        return True  # constants and submodules are described where they are defined
    doc = (obj.__dict__.get("__doc__") if inspect.isclass(obj) else obj.__doc__) or ""
    return bool(doc.strip()) and not doc.startswith(f"{obj.__name__}(")


@pytest.mark.parametrize("name", _public_modules())
def test_public_names_have_docstrings(name):
    if name.startswith(("momentctl.sim3d", "momentctl.ros2")):
        pytest.importorskip("mujoco")
    module = importlib.import_module(name)
    assert (module.__doc__ or "").strip(), f"module {name} has no docstring"
    undocumented = [
        f"{name}.{attr}" for attr in getattr(module, "__all__", ()) if not _documented(getattr(module, attr))
    ]
    assert not undocumented, f"public names without a docstring: {undocumented}"


def test_every_public_module_is_in_the_api_reference():
    from pathlib import Path

    page = (Path(__file__).resolve().parents[1] / "docs" / "api.md").read_text(encoding="utf-8")
    listed = {line.split()[1] for line in page.splitlines() if line.startswith("::: ")}
    top = {
        f"momentctl.{info.name}" for info in pkgutil.iter_modules(momentctl.__path__) if not info.name.startswith("_")
    }
    assert not top - listed, f"modules missing from docs/api.md: {sorted(top - listed)}"
