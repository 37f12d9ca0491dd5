"""Checks of one value given by a user (a config key, a command-line option, a file's field):
each returns the value, or raises a ``ValueError`` that names it and says what was wanted.
Torch-free, so that the physics check (:mod:`binpack.physics`) can use them without torch.

Example:
    >>> require_int("seed", 3, minimum=0), require_in_range("loss.gamma", 0.99, 0.0, 1.0)
    (3, 0.99)
    >>> require_int("collector.envs", 2.0)
    Traceback (most recent call last):
    ...
    ValueError: collector.envs must be an int, got 2.0 (a float)
"""

from __future__ import annotations

import importlib
import math
import operator
import sys

import numpy as np


def is_int(value) -> bool:
    """An integer (Python, numpy or 0-d integer tensor), not a bool and not a float, even an
    integer-valued one."""
    torch = sys.modules.get("torch")  # not imported: value is no tensor
    if isinstance(value, (bool, np.bool_)) or (torch is not None and isinstance(value, torch.Tensor)
                                               and value.dtype == torch.bool):
        return False
    try:
        operator.index(value)
    except TypeError:
        return False
    return True


def require_int(name: str, value, minimum: int | None = None) -> int:
    """``value`` as an int; ``ValueError`` naming ``name`` when it is no int or below ``minimum``."""
    if not is_int(value):
        kind = "a bool" if isinstance(value, (bool, np.bool_)) else f"a {type(value).__name__}"
        raise ValueError(f"{name} must be an int, got {value!r} ({kind})")
    value = operator.index(value)
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value}")
    return value


def require_finite(name: str, value) -> float:
    """``value`` as a float; ``ValueError`` naming ``name`` when it is no real number (bools and
    strings are not) or is NaN or infinite."""
    if isinstance(value, (bool, np.bool_, str, bytes)):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite number, got {value!r}") from None
    if not math.isfinite(number):
        raise ValueError(f"{name} must be a finite number, got {number}")
    return number


def require_in_range(name: str, value, low: float = -math.inf, high: float = math.inf,
                     low_allowed: bool = True) -> float:
    """``value`` as a float; ``ValueError`` naming ``name`` and the range unless it is a finite
    number in ``[low, high]`` (``low`` itself only when ``low_allowed``).

    >>> require_in_range("gamma", 1.5, 0.0, 1.0)
    Traceback (most recent call last):
    ...
    ValueError: gamma must be a finite number in [0, 1], got 1.5
    """
    if high < math.inf:
        bound = f" in [{low:g}, {high:g}]"
    elif low > -math.inf:
        bound = f" {'>=' if low_allowed else '>'} {low:g}"
    else:
        bound = ""
    try:
        number = require_finite(name, value)
    except ValueError:
        number = math.nan
    if not (low <= number <= high) or (number == low and not low_allowed):
        shown = repr(value) if isinstance(value, (str, bytes)) else value
        raise ValueError(f"{name} must be a finite number{bound}, got {shown}")
    return number


def is_import_path(spec) -> bool:
    """Whether ``spec`` has the form ``"module:Class"`` (a class of one's own, by import path).

    >>> is_import_path("mypackage.rules:LowestFirst"), is_import_path("best_fit"), is_import_path("a/b.pt")
    (True, False, False)
    """
    module, _, attribute = str(spec).partition(":")
    return bool(module) and attribute.isidentifier() and "/" not in module


def class_from_path(spec: str, base: type, what: str) -> type:
    """The subclass of ``base`` that the import path ``"module:Class"`` names; a ``ValueError``
    naming the ``what`` and ``spec`` when the module does not import or the class is no ``base``."""
    module_name, _, attribute = spec.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as error:
        raise ValueError(f"{what} {spec!r}: cannot import {module_name!r} ({error})") from None
    except Exception as error:  # the module's own code failed
        raise ValueError(f"{what} {spec!r}: importing {module_name!r} raised {type(error).__name__}: {error}") from None
    if not hasattr(module, attribute):
        raise ValueError(f"{what} {spec!r}: module {module_name!r} has no attribute {attribute!r}")
    cls = getattr(module, attribute)
    if not (isinstance(cls, type) and issubclass(cls, base)):
        raise ValueError(f"{what} {spec!r}: {module_name}.{attribute} is not a subclass of binpack's {base.__name__}")
    return cls


def require_device(name: str, value):
    """``value`` as a ``torch.device``; ``ValueError`` naming ``name`` unless torch can use it
    (a CUDA device must exist on this machine). Imports torch only when called.

    >>> require_device("device", "cpu")
    device(type='cpu')
    """
    import torch

    try:
        device = torch.device(value)
    except (RuntimeError, TypeError):
        raise ValueError(f"{name} must be a torch device (cpu, cuda, cuda:1, ...), got {value!r}") from None
    if device.type == "cuda" and not (torch.cuda.is_available() and (device.index or 0) < torch.cuda.device_count()):
        raise ValueError(f"{name}={device}: torch finds no such CUDA device ({torch.cuda.device_count()} available)")
    return device
