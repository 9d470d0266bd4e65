"""The pure parts of ``lookout eval active-objects``: the bootstrap interval, the JSON layout of
``policies``, the paired differences and the Table II ordering checks (no homes, no training)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lookout.experiments import EVALS
from lookout.experiments import eval_active_objects as E


def test_registered():
    assert EVALS["active-objects"][0] == "lookout.experiments.eval_active_objects:main"


def test_bootstrap_interval_brackets_the_mean_and_is_degenerate_for_constant_differences():
    ci = E.bootstrap_interval([1.0, 2.0, 3.0, 4.0], resamples=2000, seed=1)
    assert ci["mean"] == pytest.approx(2.5) and ci["n"] == 4
    assert 1.0 <= ci["lo"] < 2.5 < ci["hi"] <= 4.0
    assert E.bootstrap_interval([2.0, 2.0, 2.0]) == {"mean": 2.0, "lo": 2.0, "hi": 2.0, "n": 3}
    assert E.bootstrap_interval([0.5]) == {"mean": 0.5, "lo": 0.5, "hi": 0.5, "n": 1}
    # a wider level gives a wider interval on the same resamples
    narrow = E.bootstrap_interval(np.arange(10.0), level=0.5, seed=3)
    wide = E.bootstrap_interval(np.arange(10.0), level=0.95, seed=3)
    assert wide["lo"] <= narrow["lo"] and wide["hi"] >= narrow["hi"]


@pytest.mark.parametrize("bad", [[], [1.0, float("nan")], [float("inf")]])
def test_bootstrap_interval_rejects_bad_input(bad):
    with pytest.raises(ValueError):
        E.bootstrap_interval(bad)


def test_bootstrap_interval_rejects_bad_level():
    with pytest.raises(ValueError):
        E.bootstrap_interval([1.0], level=1.0)


def _cells(values: dict[str, dict[tuple[int, int], float]]) -> dict:
    return {
        p: {k: {"mAP25": v, "mAP50": v / 2, "distinct_views": 50} for k, v in per.items()} for p, per in values.items()
    }


def test_summarise_layout_per_split_mean_and_std_over_cells():
    cells = _cells({"proposed": {(1, 0): 60.0, (1, 1): 62.0, (2, 0): 70.0}})
    p = E.summarise(cells, [1, 2])["proposed"]
    assert p["mAP25"] == {
        "split1": 61.0,
        "split2": 70.0,
        "mean": 64.0,
        "std": pytest.approx(np.std([60, 62, 70])),
        "n": 3,
    }
    assert p["mAP50"]["split2"] == 35.0
    assert p["distinct_views"]["mean"] == 50.0
    json.dumps(p)  # plain JSON


def test_paired_differences_against_the_best_heuristic_per_cell():
    cells = _cells(
        {
            "proposed": {(1, 0): 60.0, (1, 1): 50.0},
            "random": {(1, 0): 40.0, (1, 1): 49.0},
            "unidirectional": {(1, 0): 55.0, (1, 1): 30.0},
            "max_distance": {(1, 0): 10.0, (1, 1): 10.0},
        }
    )
    assert E.paired(cells, "proposed", E.HEURISTIC_NAMES, "mAP25") == [5.0, 1.0]
    assert E.paired(cells, "proposed", "random", "mAP25") == [20.0, 1.0]


def _policies(means: dict[str, float]) -> dict:
    return {n: {"mAP25": {"mean": m}, "mAP50": {"mean": m / 2}} for n, m in means.items()}


PAPER_LIKE = {n: float(np.mean(v)) for n, v in E.PAPER_MAP25.items()}


def test_ordering_checks_pass_on_the_papers_table():
    ci = {
        "proposed_minus_best_heuristic.mAP25": {"mean": 12.0, "lo": 10.0, "hi": 14.0, "n": 12},
        "proposed_minus_no_context.mAP25": {"mean": 5.0, "lo": 4.0, "hi": 6.0, "n": 12},
    }
    checks = E.ordering_checks(_policies(PAPER_LIKE), ci)
    assert all(v is True for v in checks.values()), checks


def test_ordering_checks_fail_where_they_should_and_say_none_when_missing():
    means = dict(PAPER_LIKE, no_context=PAPER_LIKE["proposed"] + 1.0)
    ci = {
        "proposed_minus_best_heuristic.mAP25": {"mean": 2.5, "lo": -0.1, "hi": 5.0, "n": 12},
        "proposed_minus_no_context.mAP25": {"mean": -1.0, "lo": -2.0, "hi": 0.0, "n": 12},
    }
    checks = E.ordering_checks(_policies(means), ci)
    assert checks["main_ordering.mAP25"] is True
    assert checks["proposed_minus_best_heuristic>=2.0_and_ci_above_0"] is False  # interval touches 0
    assert checks["ablations.mAP25"] is False and checks["proposed_minus_no_context>=1.0"] is False
    missing = E.ordering_checks(_policies({"pretrain": 1.0}), {})
    assert set(missing.values()) == {None}


def test_parse_splits():
    assert E.parse_splits("1,3") == [1, 3]
    for bad in ("", "5", "1,1", "x"):
        with pytest.raises(ValueError):
            E.parse_splits(bad)


def test_parse_lambdas():
    assert E.parse_lambdas("1,0.5,2") == (1.0, 0.5, 2.0)
    assert E.parse_lambdas(",".join(map(str, E.LAMBDAS))) == E.LAMBDAS
    for bad in ("1,2", "1,2,x", "1,-1,1", "1,nan,1"):
        with pytest.raises(ValueError):
            E.parse_lambdas(bad)
    assert E.lambda_settings(E.parse_lambdas("1,5,0")) == {
        "active.lambda_k": 1.0,
        "active.lambda_e": 5.0,
        "active.lambda_p": 0.0,
    }


@pytest.mark.parametrize(
    "argv, message",
    [
        (["1,x,1"], "three comma-separated numbers"),
        (["1,1"], "three finite non-negative"),
        (["1,1,1", "--seeds", "0"], "--seeds must be >= 1"),
        (["1,1,1", "--splits", "5"], "--splits must name"),
    ],
)
def test_oracle_check_refuses_bad_arguments_before_loading_anything(argv, message, capsys):
    from lookout.experiments import active_oracle_check

    with pytest.raises(SystemExit) as e:
        active_oracle_check.main(argv)
    assert e.value.code == 2
    assert message in capsys.readouterr().err
