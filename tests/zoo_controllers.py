"""A zoo system's registered controller with its default gains (shared by the numeric and codegen tests)."""

from functools import cache

from idapbc.control.controllers import make_controller
from idapbc.runs import zoo


@cache
def zoo_controller(system: str, name: str):
    entry = zoo.get(system)
    opts = dict(zoo.defaults(system, name))
    if name.startswith("adaptive-potential"):
        opts["uncertain"] = entry.uncertain
    return make_controller(name, entry.design(), **opts)
