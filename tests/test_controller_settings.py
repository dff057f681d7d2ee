"""Each controller's settings (laws/settings.py): frozen, checked on construction
with the scenario's field-named errors, cut from the flat ``controller:`` section."""

import dataclasses

import pytest

from drake_constrained.controller_kinds import KINDS
from drake_constrained.errors import ValidationError
from drake_constrained.laws.settings import (
    CHECKS,
    SETTINGS,
    MpcSettings,
    QpSettings,
    SqpSettings,
    settings_for,
)
from drake_constrained.scenario import load_scenario
from drake_constrained.scenario_data import ControllerSettings
from drake_constrained.solvers import HORIZON_SOLVERS, QP_SOLVERS, STEP_SOLVERS


def test_every_kind_has_settings_whose_fields_are_keys_of_the_section():
    assert set(SETTINGS) == set(KINDS)
    section = {f.name for f in dataclasses.fields(ControllerSettings)}
    for cls in SETTINGS.values():
        assert {f.name for f in dataclasses.fields(cls)} <= section, cls
    # Every key the section checks is a key of the section.
    assert set(CHECKS) <= section


def test_defaults_are_the_sections_defaults():
    section = ControllerSettings()
    for kind, cls in SETTINGS.items():
        assert settings_for(kind, section) == cls(), kind


@pytest.mark.parametrize(
    "cls, field, value, allowed",
    [
        (SqpSettings, "alpha", 1.5, "a weight in [0, 1]"),
        (SqpSettings, "solver", "daqp", str(list(STEP_SOLVERS))),
        (QpSettings, "qp_solver", "snopt", str(list(QP_SOLVERS))),
        (QpSettings, "qp_tracking", "loose", "'tube' or 'feedback'"),
        (QpSettings, "qp_constraint", "exact", "'position' or 'velocity'"),
        (MpcSettings, "solver", "sqp-daqp", str(list(HORIZON_SOLVERS))),
        (MpcSettings, "horizon", 0, "an integer >= 1"),
    ],
)
def test_a_bad_value_is_refused_naming_its_field(cls, field, value, allowed):
    with pytest.raises(ValidationError) as error:
        cls(**{field: value})
    message = str(error.value)
    assert f"controller.{field}" in message and repr(value) in message
    assert allowed in message


def test_settings_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        SqpSettings().alpha = 0.3


def test_the_scenario_checks_the_kinds_own_settings():
    # sqp-daqp is a per-step solver: allowed for the SQP, not for the MPC's horizon.
    assert (
        load_scenario(
            "case1", {"controller.kind": "sqp", "controller.solver": "sqp-daqp"}, check_model=False
        ).controller.solver
        == "sqp-daqp"
    )
    with pytest.raises(ValidationError, match=r"controller\.solver.*'sqp-daqp'"):
        load_scenario(
            "case1", {"controller.kind": "mpc", "controller.solver": "sqp-daqp"}, check_model=False
        )
    # A key another kind reads is still checked, as the section always was.
    with pytest.raises(ValidationError, match=r"controller\.qp_solver"):
        load_scenario(
            "case1",
            {"controller.kind": "kinematic", "controller.qp_solver": "nope"},
            check_model=False,
        )
