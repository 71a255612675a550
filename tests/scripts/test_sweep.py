"""rhsim sweep: backend-independent rows, resume, failure rows, report and plots.

Episodes are tiny (steps=6, horizon=3) and mostly IDM; behaviour is not what is tested here,
only that a sweep runs each (config, seed) once, wherever it runs, and loses nothing.
"""

from __future__ import annotations

import csv
import importlib.util

import pytest

from scripts import sweep
from scripts.cli import UsageError, main
from scripts.sweep import backends

TINY = ["--set", "steps=6", "--set", "horizon=3", "--set", "adversary_start=1"]
ADVS = ["--adversary", "hard-brake,random"]


def read_rows(out):
    with (out / "results.csv").open(newline="") as fh:
        return list(csv.DictReader(fh))


def stable(rows):
    """Rows keyed by episode, timing columns dropped (they differ between runs)."""
    return {sweep.episode_key(r): {k: v for k, v in r.items() if k not in sweep.TIMING_COLUMNS}
            for r in rows}


def run(tmp_path, name, *extra, seeds="0:2", controller="idm", workers=1, code=0):
    out = tmp_path / name
    argv = ["sweep", "follow", "--seeds", seeds, *ADVS, *TINY, "--controller", controller,
            "--workers", str(workers), "--out", str(out), "--quiet", *extra]
    assert main(argv) == code
    return out


# ---------------------------------------------------------------------------- parsing


@pytest.mark.parametrize("text, seeds", [
    ("0:3", [0, 1, 2]), ("2:9:3", [2, 5, 8]), ("4,1,4", [4, 1]), ("0:2,7", [0, 1, 7]),
    ("5", [5]),
])
def test_parse_seeds(text, seeds):
    assert sweep.parse_seeds(text) == seeds


@pytest.mark.parametrize("text", ["3:3", "a:b", "0:4:0", "1:2:3:4", ""])
def test_parse_seeds_rejects(text):
    with pytest.raises(UsageError):
        sweep.parse_seeds(text)


@pytest.mark.parametrize("argv, needle", [
    (["--grid", "nope=1,2"], "known: steps"),          # unknown key lists the known ones
    (["--grid", "gap0=1,x"], "expected a float"),      # a value of the wrong type
    (["--grid", "a_min=1"], "a_min must be in [-100, 0)"),      # a value the config rejects
    (["--adversary", "sideways"], "known adversaries: hard-brake"),
    (["--set", "gap0"], "KEY=VALUE"),
    (["--grid", "gap0=10", "--set", "gap0=20"], "both"),
])
def test_bad_input_exit_2(tmp_path, capsys, argv, needle):
    out = tmp_path / "bad"
    assert main(["sweep", "follow", "--seeds", "0:1", "--out", str(out), *argv]) == 2
    assert needle in capsys.readouterr().err
    assert not (out / "results.csv").exists()  # validated before anything runs


# ---------------------------------------------------------------------------- backends


def test_same_rows_with_1_and_2_workers(tmp_path):
    one = read_rows(run(tmp_path, "w1", workers=1))
    two = read_rows(run(tmp_path, "w2", workers=2))
    assert len(one) == 4 and all(r["status"] == "ok" for r in one)
    assert [sweep.episode_key(r) for r in one] == [sweep.episode_key(r) for r in two]  # sorted
    assert stable(one) == stable(two)
    assert {r["seed"] for r in one} == {"0", "1"}
    assert {r["adversary"] for r in one} == {"hard-brake", "random"}


def test_rhc_rows_match_across_workers_and_a_direct_run(tmp_path):
    from scenarios.episode import run_episode
    from scenarios.library import get_scenario

    # a budget the wall clock never reaches on a loaded machine: the rows then depend on
    # (config, seed) only, which is what this test compares
    roomy = ("--set", "budget=30")
    one = read_rows(run(tmp_path, "r1", "--adversary", "worst-case", *roomy, seeds="3",
                        controller="rhc", workers=1))
    two = read_rows(run(tmp_path, "r2", "--adversary", "worst-case", *roomy, seeds="3",
                        controller="rhc", workers=2))
    assert stable(one) == stable(two)
    # the worst-case row is the episode run_episode gives for the same (config, seed)
    sc = get_scenario("follow").with_settings({"steps": "6", "horizon": "3",
                                               "adversary_start": "1", "budget": "30"})
    s = run_episode(sc, 3, controller="rhc", adversary="worst-case").summary()
    (row,) = [r for r in one if r["adversary"] == "worst-case"]
    assert float(row["robustness"]) == s["robustness"]
    assert float(row["min_gap"]) == s["min_gap"]
    assert int(row["verdict_dominant"]) == s["verdicts"]["dominant"]
    assert int(row["oracle_calls"]) == s["oracle_calls"]
    assert row["controller"] == "rhc" and row["status"] == "ok"


@pytest.mark.ray
def test_ray_backend_gives_the_same_rows(tmp_path):
    if importlib.util.find_spec("ray") is None:
        pytest.skip("ray is not installed (pip install 'rhsim[ray]')")
    local = read_rows(run(tmp_path, "local", workers=1))
    ray_rows = read_rows(run(tmp_path, "ray", "--backend", "ray", workers=2))
    assert stable(local) == stable(ray_rows)
    import ray

    assert not ray.is_initialized()  # the sweep shut down the Ray it started


# ---------------------------------------------------------------------------- resume


def test_resume_runs_only_the_missing_episodes(tmp_path, monkeypatch):
    out = run(tmp_path, "res", seeds="0:3")
    full = read_rows(out)
    assert len(full) == 6
    # simulate an interruption: the last two rows lost, the one before torn mid-write
    lines = (out / "results.csv").read_text().splitlines(keepends=True)
    (out / "results.csv").write_text("".join(lines[:-3]) + lines[-3][:25])
    ran = []
    real = backends.run_one
    monkeypatch.setattr(backends, "run_one", lambda t: ran.append(t.key) or real(t))
    res = sweep.run_sweep(sweep.make_plan(
        "follow", seeds=[0, 1, 2], adversaries=["hard-brake", "random"], controller="idm",
        settings={"steps": "6", "horizon": "3", "adversary_start": "1"}), out, progress=False)
    assert (res.ran, res.skipped, res.failed) == (3, 3, 0)
    assert sorted(ran) == sorted(sweep.episode_key(r) for r in full[-3:])
    again = read_rows(out)
    assert stable(again) == stable(full)
    assert [sweep.episode_key(r) for r in again] == [sweep.episode_key(r) for r in full]
    # the same command once more runs nothing
    ran.clear()
    res = sweep.run_sweep(sweep.make_plan(
        "follow", seeds=[0, 1, 2], adversaries=["hard-brake", "random"], controller="idm",
        settings={"steps": "6", "horizon": "3", "adversary_start": "1"}), out, progress=False)
    assert (res.ran, res.skipped, ran) == (0, 6, [])


def test_another_steps_setting_is_another_episode(tmp_path):
    """``steps`` is a setting (in the resume key); the steps an episode ran are its own
    column ``steps_run``: a sweep with --steps 3 into a --steps 2 folder runs the 3-step
    episodes instead of reusing the 2-step rows."""
    def plan(steps):
        return sweep.make_plan("follow", seeds=[0], adversaries=["hard-brake"],
                               controller="idm", settings={"steps": str(steps)})

    out = tmp_path / "st"
    assert sweep.run_sweep(plan(2), out, progress=False).ran == 1
    res = sweep.run_sweep(plan(3), out, progress=False)
    assert (res.ran, res.skipped) == (1, 0)
    rows = read_rows(out)
    assert sorted((r["steps"], r["steps_run"]) for r in rows) == [("2", "2"), ("3", "3")]


def test_a_changed_set_is_not_silently_skipped(tmp_path, capsys):
    out = run(tmp_path, "cfg")
    assert len(read_rows(out)) == 4
    run(tmp_path, "cfg", "--set", "gap0=40")  # same keys, another config: 4 new episodes
    assert "4 run, 0 already done" in capsys.readouterr().out
    rows = read_rows(out)
    assert len(rows) == 8 and {r["gap0"] for r in rows} == {"30.0", "40.0"}  # every setting
    assert "rows of other configurations" in (out / "report.md").read_text()
    # a results.csv with other columns (another version) is another sweep: refused, untouched
    text = (out / "results.csv").read_text()
    foreign = text.replace("status,error,trajectory", "config_hash,status,error", 1)
    (out / "results.csv").write_text(foreign)
    argv = ["sweep", "follow", "--seeds", "0:2", *TINY, "--grid", "gap0=20,30",
            "--controller", "idm", "--out", str(out), "--quiet"]
    assert main(argv) == 2
    assert "another sweep" in capsys.readouterr().err
    assert (out / "results.csv").read_text() == foreign


# ---------------------------------------------------------------------------- failures


def test_a_failing_episode_is_recorded_and_the_sweep_goes_on(tmp_path, capsys, monkeypatch):
    # settings are validated before the first episode, so a failure is injected at runtime
    import scenarios.episode as episode
    from synth.errors import ProblemError

    real = episode.run_episode

    def failing(scenario, seed, **kw):
        if scenario.gap0 == 25.0:
            raise ProblemError("the world rejects this gap (injected)")
        return real(scenario, seed, **kw)

    monkeypatch.setattr(episode, "run_episode", failing)
    out = run(tmp_path, "fail", "--grid", "gap0=30,25", code=1)
    rows = read_rows(out)
    assert len(rows) == 8
    bad = [r for r in rows if r["gap0"] == "25.0"]
    good = [r for r in rows if r["gap0"] == "30.0"]
    assert all(r["status"] == "failed" and r["error"].startswith("ProblemError: ")
               and "injected" in r["error"] and r["robustness"] == "" for r in bad)
    assert all(r["status"] == "ok" and r["error"] == "" for r in good) and len(good) == 4
    cap = capsys.readouterr()
    assert "4 failed" in cap.out and "4 of 8 episodes failed" in cap.err
    report = (out / "report.md").read_text()
    assert "## Failed episodes" in report and "injected" in report
    # a re-run retries the failed episodes (and only them), replacing their rows
    run(tmp_path, "fail", "--grid", "gap0=30,25", code=1)
    assert "4 run, 4 already done, 4 failed" in capsys.readouterr().out
    assert len(read_rows(out)) == 8


def test_an_injected_exception_becomes_a_row(tmp_path, monkeypatch):
    import scenarios.episode as episode

    real = episode.run_episode

    def flaky(scenario, seed, **kw):
        if seed == 1 and kw.get("adversary") == "random":
            raise RuntimeError("boom\nsecond line")
        return real(scenario, seed, **kw)

    monkeypatch.setattr(episode, "run_episode", flaky)
    rows = read_rows(run(tmp_path, "inj", workers=1, code=1))
    (bad,) = [r for r in rows if r["status"] == "failed"]
    assert (bad["seed"], bad["adversary"], bad["error"]) == ("1", "random",
                                                             "RuntimeError: boom second line")
    assert sum(r["status"] == "ok" for r in rows) == 3


# ---------------------------------------------------------------------------- outputs


def test_report_and_plots(tmp_path):
    out = run(tmp_path, "rep", "--grid", "gap0=20,30", seeds="0:1")
    rows = read_rows(out)
    assert len(rows) == 4
    assert set(sweep.columns(["gap0"])) == set(rows[0])
    assert "config" not in rows[0] and "notes" not in rows[0] and "error" in rows[0]
    report = (out / "report.md").read_text()
    assert "rhsim sweep follow --seeds 0:1" in report and "--grid gap0=20,30" in report
    outcome, rests_on = report.split("### What the steps rest on")
    for part in (outcome, rests_on):
        table = [ln for ln in part.splitlines() if ln.startswith("| hard-brake") or
                 ln.startswith("| random")]
        assert len(table) == 4  # one line per adversary x grid point
    assert "safety rate" in report and "robustness median" in report
    for name in ("outcome.png", "steps.png", "latency.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000


def test_bar_chart_without_grid(tmp_path):
    out = run(tmp_path, "bar", seeds="0:1")
    assert (out / "outcome.png").stat().st_size > 5000


def test_one_sweep_per_directory(tmp_path):
    import fcntl

    out = tmp_path / "locked"
    out.mkdir()
    plan = sweep.make_plan("follow", seeds=[0], adversaries=["random"], controller="idm",
                           settings={"steps": "1"})
    with (out / ".sweep.lock").open("a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        with pytest.raises(UsageError, match="another sweep is writing"):
            sweep.run_sweep(plan, out, progress=False)
    assert sweep.run_sweep(plan, out, progress=False).ran == 1  # released: runs


# ---------------------------------------------------------------- what the steps rest on (#20)


def test_report_counts_certified_fallback_infeasible_and_non_reproducible(tmp_path):
    """A real sweep whose episodes differ in what they rest on: rhc with a budget its steps
    fit in, rhc with a 0.1 ms budget (nothing fits: every step falls back on the clock, so the
    start is infeasible and the episode not reproducible), and the uncertified IDM. The rows
    match a direct run of the same episode, and report.md, groups.csv and steps.png count
    what the rows say, counted here from the rows themselves."""
    from scenarios.episode import run_episode
    from scenarios.library import get_scenario

    out = tmp_path / "rests"
    assert main(["sweep", "follow", "--seeds", "0", "--set", "steps=3", "--set", "horizon=3",
                 "--grid", "budget=0.3,0.0001", "--controller", "rhc,idm",
                 "--adversary", "hard-brake", "--workers", "1", "--quiet",
                 "--out", str(out)]) == 0
    rows = read_rows(out)
    assert len(rows) == 4 and all(r["status"] == "ok" for r in rows)

    # the starved rhc row is what run_episode gives: its records say what the row counts
    (starved,) = [r for r in rows if r["controller"] == "rhc" and r["budget"] == "0.0001"]
    sc = get_scenario("follow").with_settings({"steps": "3", "horizon": "3",
                                               "budget": "0.0001"})
    res = run_episode(sc, 0, controller="rhc", adversary="hard-brake")
    assert res.verdicts == ["fallback"] * 3 and all(r.clock_bound for r in res.records)
    assert starved["verdict_fallback"] == "3" and starved["certified_steps"] == "0"
    assert starved["feasible_start"] == "False" and starved["reproducible"] == "False"
    assert starved["clock_bound_steps"] == "3"
    for r in rows:  # the IDM baseline: no certificate, no fallback, no clock
        if r["controller"] == "idm":
            assert (r["verdict_idm"], r["certified_steps"], r["verdict_fallback"]) == \
                ("3", "0", "0")
            assert r["feasible_start"] == "True" and r["reproducible"] == "True"

    # the counts, from the rows, per group and in all
    def counts(rs):
        return {"steps": sum(int(r["steps_run"]) for r in rs),
                "certified": sum(int(r["certified_steps"]) for r in rs),
                "fallback": sum(int(r["verdict_fallback"]) for r in rs),
                "fallback_eps": sum(r["verdict_fallback"] != "0" for r in rs),
                "infeasible": sum(r["feasible_start"] == "False" for r in rs),
                "nonrep": sum(r["reproducible"] == "False" for r in rs),
                "clock": sum(int(r["clock_bound_steps"]) for r in rs)}

    groups = {(r["controller"], r["budget"]): counts([r]) for r in rows}
    total = counts(rows)
    assert total["infeasible"] == 1 and total["nonrep"] >= 1 and total["fallback"] >= 3

    with (out / "groups.csv").open(newline="") as fh:
        got = {(g["controller"], g["budget"]): g for g in csv.DictReader(fh)}
    assert set(got) == set(groups)
    for key, c in groups.items():
        g = got[key]
        assert g["adversary"] == "hard-brake" and g["completed"] == "1"
        assert [int(g[k]) for k in ("steps", "certified_steps", "fallback_steps",
                                    "fallback_episodes", "infeasible_starts",
                                    "not_reproducible", "clock_bound_steps")] == \
            [c["steps"], c["certified"], c["fallback"], c["fallback_eps"], c["infeasible"],
             c["nonrep"], c["clock"]]
        assert float(g["certified_rate"]) == c["certified"] / c["steps"]

    report = (out / "report.md").read_text()
    assert f"Certified {total['certified']} of {total['steps']} steps" in report
    assert f"{total['infeasible']} infeasible start" in report
    assert f"(but {total['infeasible']} infeasible start, {total['fallback_eps']} with " \
           f"fallback steps, {total['nonrep']} not reproducible)" in report
    table = report.split("### What the steps rest on")[1].split("\n\n")[1].splitlines()[2:]
    assert len(table) == 4
    for line in table:
        cells = [c.strip() for c in line.strip("|").split("|")]
        ctrl = cells[0].split(" vs ")[0]
        c = groups[(ctrl, cells[1])]
        assert cells[3] == str(c["steps"]) and cells[4].split()[0] == str(c["certified"])
        assert cells[5:10] == [str(c[k]) for k in ("fallback", "fallback_eps", "infeasible",
                                                    "nonrep", "clock")]
    assert "- seed 0, `rhc` vs `hard-brake`, budget=0.0001: infeasible start, 0 of 3 steps " \
           "certified, 3 fallback, not reproducible (3 clock-bound steps)" in report
    data = (out / "steps.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000


def test_cell_text_flags_what_is_not_certified():
    from scripts.plots.sweep import cell_text

    base = {"episodes": 4, "failed": 0, "safety_rate": 1.0, "rho_median": 0.5,
            "certified_rate": 0.75, "fallback_steps": 0, "infeasible_starts": 0,
            "not_reproducible": 0}
    assert cell_text(base) == "100%\nrho 0.5\ncert 75%"
    assert cell_text({**base, "fallback_steps": 3, "infeasible_starts": 1,
                      "not_reproducible": 2}) == "100%\nrho 0.5\ncert 75%\nfb3 inf1 nr2"
