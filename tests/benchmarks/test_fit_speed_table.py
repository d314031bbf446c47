"""The fit-speed table's baselines: SCS at its default eps (kept pixels, every pixel), and its fastest run
at equal objective."""

import pytest

from benchmarks.fit_speed import scs_baselines


def _case(solver, tol=None):
    options = {"l1": 1e-3, "max_norm": 1.0}
    if tol is not None:
        options["tol"] = tol
    return {"solver": solver, "options": options}


def _group(loose_objective, loose_all_objective=1.002):
    return [
        (_case("admm"), {"objective": 1.0002, "seconds": 0.01}),
        (_case("cvxpy-scs", 1e-3), {"objective": loose_objective, "seconds": 2.0}),
        (_case("cvxpy-scs", 1e-4), {"objective": 1.00001, "seconds": 5.0}),
        (_case("cvxpy-scs", 1e-5), {"objective": 1.0, "seconds": 8.0}),
        (_case("cvxpy-clarabel", 1e-8), {"objective": 1.0, "seconds": 1.0}),  # not SCS: never a baseline
        (_case("cvxpy-scs-all", 1e-3), {"objective": loose_all_objective, "seconds": 3.0}),
        (_case("cvxpy-scs-all", 1e-4), {"objective": 1.00001, "seconds": 7.0}),
    ]


def test_fastest_equal_scs_is_the_loose_run_inside_the_band():
    assert scs_baselines(_group(loose_objective=1.0009)) == (5.0, 7.0, 2.0)


def test_a_loose_run_outside_the_band_does_not_count():
    assert scs_baselines(_group(loose_objective=1.0011)) == (5.0, 7.0, 5.0)


def test_runs_on_every_pixel_count_for_the_fastest_equal_baseline():
    assert scs_baselines(_group(loose_objective=1.0011, loose_all_objective=1.0005)) == (5.0, 7.0, 3.0)


def test_failed_runs_are_ignored():
    group = [(_case("cvxpy-scs", 1e-4), {"error": "timeout after 900 s"}), (_case("admm"), {"objective": 2.0,
                                                                                          "seconds": 0.1})]
    assert scs_baselines(group) == (None, None, None)
    assert scs_baselines([]) == (None, None, None)


@pytest.mark.parametrize("best", [0.5, 3.0])
def test_band_is_relative_to_the_best_objective(best):
    group = [(_case("cvxpy-scs", 1e-3), {"objective": best * (1 + 9e-4), "seconds": 1.0}),
             (_case("cvxpy-scs", 1e-4), {"objective": best, "seconds": 4.0})]
    assert scs_baselines(group) == (4.0, None, 1.0)


def test_faster_keeps_the_quicker_good_run():
    from benchmarks.fit_speed import faster

    slow, quick, failed = {"seconds": 2.0}, {"seconds": 1.0}, {"error": "timeout after 900 s"}
    assert faster({}, slow) is slow
    assert faster(slow, quick) is quick and faster(quick, slow) is quick
    assert faster(quick, failed) is quick and faster(failed, quick) is quick
    assert faster({}, failed) is failed


def test_label_names_the_storage_only_when_it_is_not_uint8():
    from benchmarks.fit_speed import label

    assert label({"solver": "admm"}) == "admm"
    assert label({"solver": "admm", "storage": "uint8"}) == "admm"
    assert label({"solver": "admm", "storage": "float32"}) == "admm (float32 frames)"


def test_cpu_paths_row_gives_the_ratio_to_float32_and_the_gram_path():
    from benchmarks.fit_speed import _path_row

    case = {"trajectories": 20, "height": 40, "width": 50, "solver": "lstsq", "options": {"ridge": 1e-3},
            "storage": "uint8", "data": "dense", "env": {"P2T_INTEGER_GRAM": "float64"}}
    result = {"seconds": 1.0, "kept_pixels": 2000, "objective": 0.5, "gap": None, "iterations": 0,
              "gram_path": "float64", "gram_path_reason": "forced by P2T_INTEGER_GRAM=float64"}
    row = _path_row(case, result, {"seconds": 2.0}, [])
    assert "| uint8 (forced float64) | float64: forced by P2T_INTEGER_GRAM=float64 | 1.000 | 0.50 |" in row
    assert "3000 x 2000 (2000)" in row
