"""hslam.runner.suite (``tools/benchmark.py --suite``): its rows, commands, table, JSON and comparison."""

from __future__ import annotations

import pytest

from hslam.runner import suite


def settings(tmp_path, base=None) -> suite.Settings:
    return suite.Settings(datasets=tmp_path / "datasets", out=tmp_path / "out", cache=tmp_path / "cache",
                          config=None, city_config=tmp_path / "city.yaml", hslam_path=base)


def test_rows_in_a_fixed_order_and_only():
    cases = suite.all_cases()
    assert len(cases) == 4 + 5 * 3 + 2 * 3 + 4 * 5  # four sims: office, corridor, city, building
    assert [c.key for c in cases[:5]] == ["freiburg/intel", "freiburg/fr079", "freiburg/mit-csail",
                                          "freiburg/fr-clinic", "radish/freiburg-campus-s0"]
    assert [c.key for c in suite.all_cases(["edmonton", "city"])] == \
        [f"radish/edmonton-s{s}" for s in range(3)] + [f"sim/city-s{s}" for s in range(5)]
    assert len(suite.all_cases(["freiburg"])) == 4
    held_out = suite.all_cases(["seattle", "office"], seeds=[7, 5])
    assert [c.key for c in held_out] == ["radish/seattle-s7", "radish/seattle-s5", "sim/office-s7", "sim/office-s5"]
    assert len(suite.all_cases(seeds=[9])) == 4 + 5 + 2 + 4
    assert [c.key for c in suite.all_cases(["corrected"])] == \
        [f"corrected/{n}-s{s}" for n in ("intel", "fr079") for s in range(3)]
    with pytest.raises(ValueError, match="seeds"):
        suite.all_cases(seeds=[-1])


def test_control_rows_come_last_and_carry_perfect_odometry(tmp_path):
    plain, with_controls = suite.all_cases(), suite.all_cases(controls=True)
    assert with_controls[:len(plain)] == plain
    assert [c.key for c in with_controls[len(plain):]] == [f"control/{n}" for n in suite.RADISH]
    assert [c.key for c in suite.all_cases(["edmonton"], controls=True)] == \
        [f"radish/edmonton-s{s}" for s in range(3)] + ["control/edmonton"]
    gen = suite.generate_command(suite.Case("control", "csail"), settings(tmp_path))
    assert gen[4:6] == ["perturb", str(tmp_path / "datasets" / "radish" / "csail-corrected.log.gz")]
    flags = dict(zip(gen[8::2], gen[9::2]))  # after "-o DIR": every noise term of the model at zero
    assert flags == {k: "0" for k in ("--trans", "--xy-per-rad", "--rot", "--walk-deg", "--bias-deg", "--scale")}
    assert suite.inputs(suite.Case("control", "csail"), settings(tmp_path))[0] == \
        tmp_path / "cache" / "control" / "csail" / "log.clf.gz"


def test_commands(tmp_path):
    s = settings(tmp_path)
    city, intel = suite.Case("sim", "city", 3), suite.Case("freiburg", "intel")
    radish = suite.Case("radish", "seattle", 1)
    assert suite.generate_command(intel, s) is None
    gen = suite.generate_command(radish, s)
    assert gen[4:6] == ["perturb", str(tmp_path / "datasets" / "radish" / "seattle-corrected.log.gz")]
    run = suite.run_command(city, s)
    assert run[run.index("-c") + 1] == str(tmp_path / "city.yaml") and "--ground-truth" in run
    assert "-c" not in suite.run_command(radish, s) and "--ground-truth" not in suite.run_command(intel, s)
    log, truth = suite.inputs(radish, s)
    for p in (log, truth):
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text("")
    assert suite.generate_command(radish, s) is None  # cached
    gen = suite.generate_command(suite.Case("corrected", "fr079", 2), s)
    assert gen[4:6] == ["perturb", str(tmp_path / "datasets" / "corrected" / "freiburg-079-corrected.log.gz")]
    assert gen[-3:] == ["--seed", "2", "--overwrite"]


def test_table_json_and_compare(tmp_path):
    rows = [suite.Row("freiburg", "intel", None, scans=10, wall_s=2.0, scans_per_s=5.0, peak_mb=100.0, rel_all=0.03,
                      rel_all_odom=0.2, rel_10s=0.02, rel_10s_odom=0.03, missing=0, target_m=0.0229, ok=False),
            suite.Row("sim", "city", 0, status="failed: boom")]
    text = suite.table(rows)
    assert "| freiburg/intel | 0.0300 | 0.2000 |" in text and "**no**" in text
    assert "* sim/city-s0: failed: boom" in text
    suite.save_rows(tmp_path / "r.json", rows)
    back = suite.load_rows(tmp_path / "r.json")
    assert back == rows
    cmp = suite.compare(back, back[:1])
    assert cmp.splitlines()[2].startswith("| freiburg/intel | 0.0229 | 0.0300 | 0.0300 |")
    assert "| sim/city-s0 |" in cmp and "sim/city-s0 before: failed: boom" in cmp
    held_out = [suite.Row("sim", "office", 7, status="failed: x"), suite.Row("radish", "seattle", 5, status="failed: y")]
    keys = [line.split(" | ")[0] for line in suite.compare(held_out, rows).splitlines()[2:6]]
    assert keys == ["| freiburg/intel", "| radish/seattle-s5", "| sim/office-s7", "| sim/city-s0"]


def test_reuse_scores_a_finished_run_without_running_it(tmp_path, monkeypatch):
    s = settings(tmp_path)
    case = suite.Case("freiburg", "intel")
    monkeypatch.setattr(suite, "execute", lambda *a: (_ for _ in ()).throw(AssertionError("ran again")))
    path = suite.proc_file(case, s)
    path.parent.mkdir(parents=True)
    path.write_text('{"returncode": 2, "wall_s": 1.5, "error": "hslam: error: boom"}\n')
    [row] = suite.run_suite([case], s, jobs=1, reuse=True, log=lambda line: None)
    assert row.status == "failed: hslam: error: boom"
