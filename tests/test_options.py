"""sandbox.options: the one wording of 'this value is not allowed'."""

import ast
import dataclasses
import importlib
import re
import typing
from pathlib import Path
from typing import Literal

import pytest

from sandbox.options import SettingError, check_choice, did_you_mean, settings_class


def test_accepts_each_allowed_value_and_returns_it():
    for v in ("frozen", "state"):
        assert check_choice(v, Literal["frozen", "state"], "ray_yaw") == v
    for v in (True, False, "auto"):
        assert check_choice(v, (True, False, "auto"), "compile_stage") is v


@pytest.mark.parametrize("bad", ["Frozen", "", "froze", 0, None, 1.0])
def test_refuses_unknown_values_listing_the_allowed_ones(bad):
    with pytest.raises(ValueError, match=r"^NMPCSettings\.ray_yaw must be one of 'frozen', 'state', got ") as err:
        check_choice(bad, Literal["frozen", "state"], "NMPCSettings.ray_yaw")
    assert repr(bad) in str(err.value)


def test_bool_is_not_taken_for_an_int_or_the_reverse():
    with pytest.raises(ValueError, match=r"^compile_stage must be one of True, False, 'auto', got 1$"):
        check_choice(1, (True, False, "auto"), "compile_stage")
    with pytest.raises(ValueError, match=r"^n must be one of 1, 2, got True$"):
        check_choice(True, (1, 2), "n")


def test_did_you_mean_names_the_closest_option_only_when_close():
    assert did_you_mean("Frozen", ["frozen", "state"]) == " (did you mean 'frozen'?)"
    assert did_you_mean("xyzzy", ["frozen", "state"]) == ""


def test_allowed_must_be_an_iterable_or_a_literal_type():
    with pytest.raises(TypeError, match=r"^check_choice: allowed must be an iterable or a Literal type, got 5$"):
        check_choice(1, 5, "n")


# --- the meta-test: every settings class refuses unknown fields and wrong-typed values ---------

SANDBOX = Path(__file__).resolve().parents[1] / "sandbox"


def settings_classes() -> list[tuple[str, str]]:
    """(module, class) of every dataclass in sandbox/ named *Settings or *Weights, found in the
    source, so that a new one is walked without being listed here."""
    found = []
    for path in sorted(SANDBOX.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef) and node.name.endswith(("Settings", "Weights")):
                names = [ast.unparse(d) for d in node.decorator_list]
                if any("dataclass" in n for n in names):
                    module = ".".join(path.relative_to(SANDBOX.parent).with_suffix("").parts)
                    found.append((module, node.name))
    return found


SETTINGS = settings_classes()


def _load(module: str, name: str) -> type:
    return getattr(importlib.import_module(module), name)


def test_the_walk_finds_the_known_settings():
    names = {name for _, name in SETTINGS}
    assert {"NMPCSettings", "SafetySettings", "CompensationSettings", "LinearMPCSettings", "SCPSettings"} <= names
    assert len(SETTINGS) >= 15, SETTINGS


def _wrong_values(annotation) -> list:
    """Values of the wrong type for a field annotated so: what a TOML user gets wrong (a quoted
    number, a number for a name, a word for a flag), and an object no annotation takes."""
    args = typing.get_args(annotation)
    kinds = set(args) | {annotation}
    values: list = [object()]
    if kinds & {float, int}:
        values.append("1.0")
    if kinds & {bool}:
        values.append("true")
    if typing.get_origin(annotation) is typing.Literal or str in kinds:
        values.append(12345)
    return values


@pytest.mark.parametrize("module, name", SETTINGS, ids=[n for _, n in SETTINGS])
def test_every_settings_class_refuses_unknown_fields_and_wrong_types(module, name):
    cls = _load(module, name)
    assert getattr(cls, "__settings_class__", False), f"{name}: decorate it with sandbox.options.settings_class"
    fields = [f.name for f in dataclasses.fields(cls) if f.init]
    near = fields[0][:-1] + ("x" if fields[0][-1] != "x" else "y")  # a typo of the first field
    with pytest.raises(SettingError) as err:
        cls(**{near: 1})
    text = str(err.value)
    assert f"'{near}'" in text and f"did you mean '{fields[0]}'?" in text, text
    assert all(f in text for f in fields), f"{name}: the message lists every field: {text}"
    with pytest.raises(SettingError, match=f"^unknown {name} field 'zzz_no_such_field'; known: "):
        cls(zzz_no_such_field=1)
    hints = typing.get_type_hints(cls)
    for field in fields:
        for value in _wrong_values(hints[field]):
            # a SettingError, or the class's own ValueError: either names the field
            with pytest.raises(ValueError, match=re.escape(field)):
                cls(**{field: value})


def test_a_settings_class_checks_positional_arguments_and_replace():
    @settings_class
    @dataclasses.dataclass(frozen=True)
    class Demo:
        n: int = 1
        mode: typing.Literal["a", "b"] = "a"

    assert Demo(2, "b") == Demo(n=2, mode="b")
    with pytest.raises(SettingError, match=r"^Demo\.n must be an integer, got 'x'$"):
        Demo("x")
    with pytest.raises(SettingError, match=r"^Demo\.mode must be one of 'a', 'b', got 'c'$"):
        dataclasses.replace(Demo(), mode="c")
    with pytest.raises(SettingError, match=r"^unknown Demo field 'nn' \(did you mean 'n'\?\); known: n, mode$"):
        dataclasses.replace(Demo(), nn=3)


def test_a_setting_error_is_a_value_error_and_a_type_error():
    assert issubclass(SettingError, ValueError) and issubclass(SettingError, TypeError)


def test_check_value_refuses_nan_and_bool_for_numbers():
    from sandbox.options import check_value

    assert check_value(2, float, "x") == 2
    for bad in (float("nan"), float("inf"), True, "1"):
        with pytest.raises(SettingError, match=r"^S\.x must be a finite number, got "):
            check_value(bad, float, "S.x")
    assert check_value(float("inf"), float, "x", allow_inf=True) == float("inf")
    with pytest.raises(SettingError, match=r"must be a list of 3 finite numbers, got \[1, 2\]"):
        check_value([1, 2], tuple[float, float, float], "S.v")
