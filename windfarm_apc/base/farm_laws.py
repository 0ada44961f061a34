"""The farm laws by name: the one list of the built-in laws and their defaults, and how a law
from outside the repository is named (docs/writing-a-farm-law.md).

A law is named in a scenario (``farm_controller.law``), on the command line (``simulate
--law``, ``up --law``, ``bench control --laws``) and in the benchmarks by one of:

* a built-in name (:data:`BUILTIN_LAWS`; their classes are in
  ``windfarm_apc_services.farm_controller.laws``);
* the name of a Python entry point in the group :data:`ENTRY_POINT_GROUP` (``[project.entry-points."windfarm_apc.farm_laws"]``
  in the plug-in's ``pyproject.toml``: ``my_p_law = "my_farm_law:ProportionalLaw"``);
* ``module:Class``, a class importable from the Python path.

This module knows the names only; it imports no law (the base layer imports no service).
:func:`check_law_name` says whether a name can be a law without importing its code;
:func:`load_law_object` imports a plug-in's class.
"""

from __future__ import annotations

import importlib
import re
from importlib.metadata import EntryPoint, entry_points

#: The study's literal law, the farm's default (water-filled feed-forward, anti-windup), open
#: loop (the study's case 0), greedy (case 4), an IEC-style plant PI and NREL hycon's law.
BUILTIN_LAWS = ("closed_loop", "closed_loop_aw", "open_loop", "greedy", "plant_pi", "hycon")
#: The law a scenario runs unless it names another.
DEFAULT_LAW = "closed_loop_aw"
#: The laws ``windfarm-apc bench control`` runs unless told otherwise.
BENCH_LAWS = ("closed_loop", "closed_loop_aw", "open_loop", "plant_pi", "hycon")
#: The law a running farm controller falls back to when its law raises or returns no number.
FALLBACK_LAW = "closed_loop_aw"
#: The entry-point group a package registers its farm laws in.
ENTRY_POINT_GROUP = "windfarm_apc.farm_laws"

_DOTTED = r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*"
_MODULE_CLASS = re.compile(rf"^{_DOTTED}:{_DOTTED}$")


def installed_laws() -> dict[str, EntryPoint]:
    """The farm laws installed packages register (entry-point name -> entry point)."""
    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def is_module_class(name: str) -> bool:
    """``module:Class`` (dotted names on both sides)."""
    return bool(_MODULE_CLASS.match(name))


def valid_law_names() -> str:
    """The names a law can have now, for an error message."""
    plugins = sorted(set(installed_laws()) - set(BUILTIN_LAWS))
    names = ", ".join(BUILTIN_LAWS + tuple(plugins))
    return f"{names}, or module:Class"


def check_law_name(name: object) -> str:
    """``name`` if it can name a law (built-in, installed entry point, or ``module:Class``:
    the form only, its code is not imported); otherwise a ``ValueError`` that lists the
    valid names."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"a farm law's name must be a non-empty string, got {name!r}")
    if name in BUILTIN_LAWS or is_module_class(name) or name in installed_laws():
        return name
    raise ValueError(f"unknown farm law {name!r}; one of {valid_law_names()}")


def load_law_object(name: str) -> object:
    """The object a plug-in law's name stands for (its entry point's, or ``module:Class``'s),
    imported; a ``ValueError`` naming the law when it cannot be."""
    if name in BUILTIN_LAWS:
        raise ValueError(f"{name!r} is a built-in law (windfarm_apc_services.farm_controller.laws)")
    plugins = installed_laws()
    if name in plugins:
        where = f"entry point {name!r} ({plugins[name].value}) of group {ENTRY_POINT_GROUP}"
        loader = plugins[name].load
    elif is_module_class(name):
        where = f"farm law {name!r}"
        module_name, _, attr = name.partition(":")

        def loader() -> object:
            obj: object = importlib.import_module(module_name)
            for part in attr.split("."):
                obj = getattr(obj, part)
            return obj
    else:
        raise ValueError(f"unknown farm law {name!r}; one of {valid_law_names()}")
    try:
        return loader()
    except Exception as exc:  # an import error, a missing name, the plug-in's own failure
        raise ValueError(f"{where} could not be loaded: {type(exc).__name__}: {exc}") from exc
