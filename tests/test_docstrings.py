"""Every public module, class, function and method has a docstring that names its arguments."""

import dataclasses
import importlib
import inspect
import pkgutil
import re

import pytest

import oip_drake

MODULES = sorted(
    name for name in ["oip_drake", *(m.name for m in pkgutil.walk_packages(oip_drake.__path__, "oip_drake."))]
)


def _gaps(obj, name: str) -> list[str]:
    own = obj.__dict__.get("__doc__") if inspect.isclass(obj) else obj.__doc__
    doc = (own if inspect.isclass(obj) else inspect.getdoc(obj)) or ""
    if not doc.strip():
        return [f"{name}: no docstring"]
    if dataclasses.is_dataclass(obj) and doc.startswith(f"{obj.__name__}("):
        return [f"{name}: only the signature dataclasses generate"]
    try:
        parameters = inspect.signature(obj).parameters.values()
    except (TypeError, ValueError):
        return []
    missing = [
        p.name
        for p in parameters
        if p.name not in ("self", "cls")
        and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
        and not re.search(rf"\b{re.escape(p.name)}\b", doc)
    ]
    return [f"{name}: arguments not described: {', '.join(missing)}"] if missing else []


@pytest.mark.parametrize("module_name", MODULES)
def test_public_api_is_documented(module_name):
    module = importlib.import_module(module_name)
    gaps = [] if (module.__doc__ or "").strip() else ["module: no docstring"]
    for attribute, obj in vars(module).items():
        if attribute.startswith("_") or getattr(obj, "__module__", None) != module_name:
            continue
        if inspect.isfunction(obj):
            gaps += _gaps(obj, attribute)
        elif inspect.isclass(obj):
            gaps += _gaps(obj, attribute)
            for member_name, member in vars(obj).items():
                if member_name.startswith("_"):
                    continue
                if isinstance(member, (staticmethod, classmethod)):
                    member = member.__func__
                if inspect.isfunction(member) and member.__module__ != module_name:
                    continue  # added by a framework, e.g. pydrake's scalar conversion (ToAutoDiffXd)
                if inspect.isfunction(member):
                    gaps += _gaps(member, f"{attribute}.{member_name}")
                elif isinstance(member, property) and not (member.__doc__ or "").strip():
                    gaps.append(f"{attribute}.{member_name}: property without docstring")
    assert not gaps, "\n".join(gaps)
