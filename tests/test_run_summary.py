"""The typed run record (``run_summary.RunSummary``): ``summary.json`` read back and
written again is the same bytes, for runs of every controller kind, both internal
loops, the body kind and a horizon optimum; bad records are refused naming the key."""

from __future__ import annotations

import json

import pytest

from drake_constrained.errors import ValidationError
from drake_constrained.results import write_json
from drake_constrained.run_summary import RECORD_KEYS, RunSummary, Stop
from drake_constrained.scenario import load_scenario
from drake_constrained.simulation import simulate

#: Short runs: every controller kind, both loops, the body kind, a stopped run.
RUNS = [
    ("case1", {"controller.kind": "kinematic"}),
    ("case1", {"controller.kind": "sqp", "controller.alpha": 0.5}),
    ("case1", {"controller.kind": "sqp", "controller.solver": "sqp-daqp"}),
    ("case2", {"controller.kind": "qp", "controller.alpha": 0.5}),
    ("case2", {"controller.kind": "diffik"}),
    ("case1", {"controller.kind": "diffik-constrained"}),
    ("case1", {"controller.kind": "mpc", "controller.horizon": 2}),
    ("case1", {"controller.kind": "kinematic", "internal_loop.kind": "dynamic"}),
    ("case1", {"controller.kind": "sqp", "internal_loop.kind": "dynamic"}),
    ("case1", {"controller.kind": "sqp", "constraint.kind": "body"}),
    ("case1", {"controller.kind": "kinematic", "constraint.kind": "body"}),
    ("panda_surgery_rcm", {"controller.kind": "qp"}),
]


def _file_text(data) -> str:
    """What ``results.write_json`` writes for ``data``."""
    return json.dumps(data, indent=2, allow_nan=True) + "\n"


@pytest.fixture(scope="module")
def summaries(tmp_path_factory) -> list[tuple[str, str]]:
    """(label, the text of its summary.json) of each run of ``RUNS``."""
    folder = tmp_path_factory.mktemp("summaries")
    out = []
    for i, (name, overrides) in enumerate(RUNS):
        result = simulate(scenario=load_scenario(name, {"duration": 0.3, **overrides}))
        path = write_json(folder / f"{i}.json", result.summary.to_json())
        out.append((f"{name} {overrides}", path.read_text()))
    return out


def test_round_trip_is_byte_identical(summaries):
    for label, text in summaries:
        record = RunSummary.from_json(json.loads(text))
        assert _file_text(record.to_json()) == text, label
        # Nothing a run writes is left to ``study`` (that is for the studies' keys).
        assert dict(record.study) == {}, label


def test_record_fields_are_the_files_values(summaries):
    # Independent of to_json: the file's values by key against the fields.
    for label, text in summaries:
        data = json.loads(text)
        record = RunSummary.from_json(data)
        assert record.W_k == data["W_k"] and record.W_r == data["W_r"], label
        assert list(record.theta_final) == data["theta_final"], label
        assert [f.step for f in record.failed_steps] == [f["step"] for f in data["failed_steps"]]
        dynamic = data["settings"]["internal_loop"]["kind"] == "dynamic"
        assert (record.saturation is not None) == dynamic, label
        assert (data["torque_saturation_fraction"] is not None) == dynamic, label
        body = data["settings"]["constraint"]["kind"] == "body"
        assert (record.body is not None) == body, label
        if body:
            assert record.body.at_theta_n_max == data["body_residual_at_theta_n_max"]
        assert record.stop == Stop(data["stopped_at_s"], data["stop_reason"]), label
        has_bound = "acceleration_bound_used" in data
        assert (record.acceleration_bound is not None) == has_bound, label
    kinds = {json.loads(t)["controller"] for _, t in summaries}
    assert kinds == {"kinematic", "sqp", "qp", "diffik", "diffik-constrained", "mpc"}


def test_optimal_run_round_trip(tmp_path):
    from drake_constrained.studies.optimal import solve_scenario

    scenario = load_scenario("case1", {"controller.alpha": 0.5, "duration": 0.4})
    run = solve_scenario(scenario, start="sqp", horizon=0.2)
    path = write_json(tmp_path / "summary.json", run.result.summary.to_json())
    text = path.read_text()
    data = json.loads(text)
    record = RunSummary.from_json(data)
    assert _file_text(record.to_json()) == text
    assert record.controller == "optimal"
    # The optimum's own keys, in their order, after the run's.
    assert list(record.study) == [k for k in data if k not in RECORD_KEYS]
    assert record.study["objective"] == run.solution.objective
    assert list(data)[:2] == ["scenario", "controller"]


def test_updated_replaces_a_field_and_appends_the_rest(summaries):
    record = RunSummary.from_json(json.loads(summaries[0][1]))
    new = record.updated({"controller": "optimal", "objective": 1.5, "stop_reason": "x"})
    assert new.controller == "optimal" and record.controller == "kinematic"
    assert new.study == {"objective": 1.5}
    assert new.stop == Stop(record.stop.at_s, "x")
    keys = list(new.to_json())
    assert keys[1] == "controller" and keys[-1] == "objective"


def test_old_records_without_optional_keys_are_read(summaries):
    data = json.loads(summaries[0][1])
    for key in (
        "stopped_at_s",
        "stop_reason",
        "acceleration_bound_used",
        "torque_saturation_fraction",
        "torque_max_over_limit",
        "torque_saturation_first_s",
    ):
        del data[key]
    record = RunSummary.from_json(data)
    assert record.stop is None and record.acceleration_bound is None
    assert record.saturation is None and not record.stopped
    assert "stopped_at_s" not in record.to_json()


@pytest.mark.parametrize(
    ("key", "value", "field"),
    [
        ("W_k", None, "summary.W_k"),
        ("W_k", "1.0", "summary.W_k"),
        ("steps", 1.5, "summary.steps"),
        ("steps", True, "summary.steps"),
        ("degraded", 0, "summary.degraded"),
        ("theta_final", [0.1, "a"], "summary.theta_final"),
        ("failed_steps", [{"step": 1, "t": 0.1}], "summary.failed_steps.solver_code"),
        ("stop_reason", 3, "summary.stop_reason"),
        ("settings", [], "summary.settings"),
    ],
)
def test_wrong_type_is_refused_naming_the_key(summaries, key, value, field):
    data = json.loads(summaries[0][1])
    data[key] = value
    with pytest.raises(ValidationError) as error:
        RunSummary.from_json(data)
    assert error.value.field == field
    assert str(error.value).startswith(f"{field}: got ")


@pytest.mark.parametrize("key", ["scenario", "W_r", "failed_steps", "settings", "theta_final"])
def test_missing_required_key_is_refused_naming_it(summaries, key):
    data = json.loads(summaries[0][1])
    del data[key]
    with pytest.raises(ValidationError) as error:
        RunSummary.from_json(data)
    assert error.value.field == f"summary.{key}"


def test_half_an_optional_part_is_refused(summaries):
    data = json.loads(summaries[0][1])
    del data["stop_reason"]
    with pytest.raises(ValidationError) as error:
        RunSummary.from_json(data)
    assert error.value.field == "summary.stop_reason"


def test_record_is_frozen(summaries):
    record = RunSummary.from_json(json.loads(summaries[0][1]))
    with pytest.raises(AttributeError):
        record.W_k = 0.0
    with pytest.raises(TypeError):
        record["W_k"] = 0.0
