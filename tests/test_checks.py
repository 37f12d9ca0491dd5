"""binpack.checks: the one place a user-given count or number is checked."""

import math
import subprocess
import sys

import numpy as np
import pytest
import torch

from binpack.checks import class_from_path, is_int, require_finite, require_in_range, require_int


@pytest.mark.parametrize("value, expected", [
    (3, True), (np.int64(3), True), (torch.tensor(3), True), (True, False), (np.bool_(True), False),
    (torch.tensor(True), False), (3.0, False), ("3", False), (None, False),
])
def test_is_int_takes_integers_only(value, expected):
    assert is_int(value) is expected


@pytest.mark.parametrize("args, expected", [
    (("x", 0.5, 0.0, 1.0), 0.5), (("x", 1, 0.0, 1.0), 1.0), (("x", 0, 0.0), 0.0), (("x", np.float32(2.5), 0.0), 2.5),
    (("x", -1e300), -1e300),
])
def test_require_in_range_returns_the_number(args, expected):
    assert require_in_range(*args) == expected


@pytest.mark.parametrize("args, kwargs, message", [
    (("gamma", 1.5, 0.0, 1.0), {}, "gamma must be a finite number in [0, 1], got 1.5"),
    (("lr", 0, 0.0), {"low_allowed": False}, "lr must be a finite number > 0, got 0"),
    (("lr", -0.25, 0.0), {}, "lr must be a finite number >= 0, got -0.25"),
    (("lr", math.nan, 0.0), {}, "lr must be a finite number >= 0, got nan"),
    (("lr", math.inf), {}, "lr must be a finite number, got inf"),
    (("lr", True, 0.0), {}, "lr must be a finite number >= 0, got True"),
    (("lr", "2", 0.0), {}, "lr must be a finite number >= 0, got '2'"),
    (("lr", [1.0], 0.0), {}, "lr must be a finite number >= 0, got [1.0]"),
])
def test_require_in_range_names_the_value_and_its_range(args, kwargs, message):
    with pytest.raises(ValueError) as error:
        require_in_range(*args, **kwargs)
    assert str(error.value) == message


def test_require_int_and_finite_name_what_was_wanted():
    with pytest.raises(ValueError, match=r"^n must be an int >= 1, got 0$"):
        require_int("n", 0, minimum=1)
    with pytest.raises(ValueError, match=r"^n must be an int, got True \(a bool\)$"):
        require_int("n", True)
    with pytest.raises(ValueError, match=r"^s must be a finite number, got nan$"):
        require_finite("s", float("nan"))


def test_the_checks_and_the_physics_check_import_without_torch():
    code = "import sys, binpack.checks, binpack.physics; print(sorted({'torch', 'torchrl'} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_class_from_path_names_what_went_wrong(tmp_path, monkeypatch):
    (tmp_path / "raises_on_import.py").write_text("x = 1 / 0\n")
    (tmp_path / "rules.py").write_text("class Rule(int):\n    pass\n\nclass Other:\n    pass\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert class_from_path("rules:Rule", int, "rule") is __import__("rules").Rule
    for spec, message in [
        ("raises_on_import:X", "rule 'raises_on_import:X': importing 'raises_on_import' raised ZeroDivisionError: "
                               "division by zero"),
        ("rules:Rul", "rule 'rules:Rul': module 'rules' has no attribute 'Rul'"),
        ("rules:Other", "rule 'rules:Other': rules.Other is not a subclass of binpack's int"),
        ("no_such_module_here:X", "rule 'no_such_module_here:X': cannot import 'no_such_module_here' "
                                  "(No module named 'no_such_module_here')"),
    ]:
        with pytest.raises(ValueError) as error:
            class_from_path(spec, int, "rule")
        assert str(error.value) == message
