"""Built-in firmware apps, by name: ``get_app`` imports only the one a robot runs (each app
module registers itself on import); ``load_all`` imports every one (to list them)."""
from __future__ import annotations

import importlib

BUILTIN = {"ap-polygon": "ap_polygon", "fish-school": "fish_school", "flores": "flores", "lft": "lft",
           "observer-lf": "observer_lf", "rf-polygon": "rf_polygon"}


def load(name: str) -> bool:
    """Import the module of built-in app ``name``; False if there is no such built-in app."""
    module = BUILTIN.get(name)
    if module is None:
        return False
    importlib.import_module(f"{__name__}.{module}")
    return True


def load_all() -> None:
    for name in BUILTIN:
        load(name)
