"""The user's code, named as 'module:callable' (experts, state functions) or 'module:Id' (Gymnasium envs).

A name is imported with the working folder on the import path, as `python -m` has it, so a `my_experts.py`
beside the user resolves from the `tubedagger` command too; `resolve_callable` says what failed in a
ValueError naming the spec.
"""

from __future__ import annotations

import importlib
import os
import sys
from typing import Any


def import_user_module(name: str):
    """`importlib.import_module(name)` with the working folder on the import path, as `python -m` has it
    (a console script's path starts at its own bin folder): a `my_experts.py` beside the user resolves."""
    here = os.getcwd()
    if here not in sys.path and "" not in sys.path:
        sys.path.append(here)  # after the installed packages: a local file never shadows one of them
    return importlib.import_module(name)


def resolve_callable(spec: str, *, what: str = "expert",
                     example: str = "tubedagger.host.experts:brax_inverted_pendulum") -> Any:
    """The object named by 'package.module:attr' (attr may be dotted); ValueError naming what failed.

    `what` is what the callable is for the messages ("expert", "state function"), `example` a valid spec.
    """
    if not isinstance(spec, str) or spec.count(":") != 1 or not all(spec.split(":")):
        raise ValueError(f"{what} {spec!r}; allowed: 'module:callable', e.g. {example!r}")
    module_name, attr = spec.split(":")
    try:
        module = import_user_module(module_name)
    except Exception as error:  # ImportError, or whatever the module raises while importing
        raise ValueError(f"{what} {spec!r}: module {module_name!r} does not import "
                         f"({type(error).__name__}: {error})") from None
    target = module
    for part in attr.split("."):
        if not hasattr(target, part):
            raise ValueError(f"{what} {spec!r}: module {module_name!r} has no attribute {attr!r}")
        target = getattr(target, part)
    if not callable(target):
        raise ValueError(f"{what} {spec!r}: {attr!r} is a {type(target).__name__}, not a callable")
    return target
