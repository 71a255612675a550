"""The run figures (issue 20): the trajectory plot draws the run's own predicates, their
robustness, time headway and time to collision and the first violation; ``rhsim plot`` overlays
several runs or a sweep folder; the animation is cropped to the cars.

Values are checked against numpy on the CSV columns (read here with the csv module), and the
figures by their matplotlib artists (lines, labels, gids), not pixels. Runs are hand-written
files (no solver), except one short IDM run through the CLI.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from scripts.cli import main
from scripts.plots import predicates
from scripts.plots.overlay import overlay_figure, run_labels
from scripts.plots.trajectory import analyse, read_trajectory, trajectory_figure

COLUMNS = ("k", "time", "gap", "v", "vl", "u", "w", "verdict", "latency_ms", "oracle_calls",
           "robustness_so_far")


def write_run(d: Path, *, n=20, gap0=30.0, dgap=-1.5, v0=25.0, dv=-1.0, vl=20.0, u=-1.0,
              phi="vl >= -1 -> (gap >= 5 & v >= 0 & v <= 40)", **summary) -> Path:
    """A hand-made run folder: N steps of a straight-line trajectory (not physics: the
    figures only read the columns), and a summary.json with ``phi``."""
    d.mkdir(parents=True, exist_ok=True)
    ks = np.arange(n + 1)
    gap, v = gap0 + dgap * ks, v0 + dv * ks
    with (d / "trajectory.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for k in ks:
            step = k < n
            w.writerow([k, 0.2 * k, gap[k], v[k], vl, u if step else "", 0.0 if step else "",
                        "dominant" if step else "", 1.0 if step else "", 1 if step else "",
                        0.0 if step else ""])
    base = {"scenario": "follow", "seed": 0, "controller": "rhc", "adversary": "worst-case",
            "collided": False, "robustness": 0.0, "phi": phi,
            "config": {"horizon": 5, "eps": 0.1, "a_min": -6.0, "a_max": 3.0, "d_safe": 5.0,
                       "v_max": 40.0}}
    for key, value in summary.items():
        if key == "config":
            base["config"].update(value)
        else:
            base[key] = value
    (d / "summary.json").write_text(json.dumps(base))
    return d


def columns(d: Path) -> dict[str, np.ndarray]:
    """The CSV's numeric columns by the csv module (the final row's empty inputs dropped)."""
    with (d / "trajectory.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    out = {c: np.array([float(r[c]) for r in rows]) for c in ("time", "gap", "v", "vl")}
    for c in ("u", "w"):
        out[c] = np.array([float(r[c]) for r in rows if r[c] != ""])
    return out


def lines_by_label(ax) -> dict[str, object]:
    return {ln.get_label(): ln for ln in ax.get_lines()}


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    import matplotlib.pyplot as plt

    plt.close("all")


# ============================================================================ predicates


def test_per_predicate_robustness_is_each_term_on_the_csv(tmp_path):
    phi = "vl >= -1 -> (gap >= 0.8*v + 2 & v >= 0 & v <= 40 & a >= -5)"
    d = write_run(tmp_path / "r", phi=phi)
    c = columns(d)
    view = analyse(read_trajectory(d / "trajectory.csv"), phi)
    a = np.append(c["u"], c["u"][-1])  # the final state reads the last input, as the run does
    expected = {"gap - 0.8*v >= 2": c["gap"] - 0.8 * c["v"] - 2, "v >= 0": c["v"],
                "v <= 40": 40 - c["v"], "a >= -5": a + 5}
    assert set(view.rho_pred) == set(expected)
    for text, values in expected.items():
        np.testing.assert_allclose(view.rho_pred[text], values, rtol=0, atol=1e-12)
    # rho(phi, t) = max(-(vl + 1), min of the terms); the assumption holds (vl = 20)
    terms = np.min(np.vstack(list(expected.values())), axis=0)
    np.testing.assert_allclose(view.rho_phi, np.maximum(-(c["vl"] + 1), terms), atol=1e-12)
    # the headline is the least state and the term equal to it there
    t = int(np.argmin(terms))
    k, val, tight = view.headline
    assert (k, tight) == (t, [min(expected, key=lambda s: expected[s][t])])
    assert val == pytest.approx(terms[t])


def test_a_temporal_guarantee_names_the_term_inside_its_window(tmp_path):
    d = write_run(tmp_path / "r", dgap=-0.5, v0=30.0, dv=0.0)  # gap 30 - 0.5 k, v = 30
    c = columns(d)
    view = analyse(read_trajectory(d / "trajectory.csv"), "G[0,4](gap >= 5) & v >= 0")
    windowed = np.array([np.min(c["gap"][t:t + 5] - 5) for t in range(len(c["gap"]) - 4)])
    expected = np.minimum(windowed, c["v"][:len(windowed)])
    np.testing.assert_allclose(view.rho_phi, expected, atol=1e-12)
    t = int(np.argmin(expected))  # the last decided state, 16: its window's gap[20] - 5 = 15
    assert (t, expected[t]) == (16, 15.0) and c["gap"][t] - 5 == 17.0
    assert view.headline == (16, 15.0, ["gap >= 5"])  # found at t + 4, inside the window


def test_first_violation_and_the_terms_negative_there(tmp_path):
    d = write_run(tmp_path / "r")  # gap 30 - 1.5 k: below 5 from k = 17 on; v = 25 - k >= 5
    c = columns(d)
    view = analyse(read_trajectory(d / "trajectory.csv"), "vl >= -1 -> (gap >= 5 & v >= 0)")
    first = int(np.flatnonzero(c["gap"] < 5)[0])
    assert first == 17 and view.violation == (first, ["gap >= 5"])
    ok = write_run(tmp_path / "ok", dgap=-0.5)
    assert analyse(read_trajectory(ok / "trajectory.csv"), "gap >= 5").violation is None


def test_a_failed_assumption_satisfies_phi_vacuously(tmp_path):
    d = write_run(tmp_path / "r", vl=-3.0)  # vl >= -1 fails: phi holds whatever the gap
    c = columns(d)
    view = analyse(read_trajectory(d / "trajectory.csv"), "vl >= -1 -> gap >= 5")
    assert view.violation is None
    np.testing.assert_allclose(view.rho_phi, np.maximum(-(c["vl"] + 1), c["gap"] - 5))
    assert view.headline[1:] == (2.0, ["vl >= -1"])  # -(vl + 1) = 2 once gap - 5 < 2


def test_negated_predicates_are_drawn_in_their_polarity():
    atoms = predicates.atoms("vl >= -1 -> !(gap < 5) & !(v > 40)")
    assert [(a.role, a.text) for a in atoms] == [("guarantee", "gap >= 5"),
                                                 ("guarantee", "v <= 40"),
                                                 ("assume", "vl >= -1")]
    gap, speed = atoms[0], atoms[1]
    assert gap.violated_below and not speed.violated_below
    assert gap.threshold({"gap": np.zeros(3)}).tolist() == [5.0, 5.0, 5.0]


def test_headway_and_time_to_collision_by_hand():
    gap, v, vl = np.array([20.0, 10.0, 5.0, 8.0]), np.array([20.0, 10.0, 0.0, 4.0]), \
        np.array([10.0, 10.0, 0.0, 6.0])
    np.testing.assert_array_equal(predicates.headway(gap, v), [1.0, 1.0, np.nan, 2.0])
    np.testing.assert_array_equal(predicates.time_to_collision(gap, v, vl),
                                  [2.0, np.nan, np.nan, np.nan])  # closing only at t = 0


# ============================================================================ trajectory figure


def test_figure_draws_the_users_predicates_not_the_scenarios(tmp_path):
    phi = "vl >= -1 -> (gap >= 0.8*v + 2 & v <= 38)"
    d = write_run(tmp_path / "r", phi=phi)
    c = columns(d)
    fig = trajectory_figure(d / "trajectory.csv", json.loads((d / "summary.json").read_text()))
    ax_gap, ax_v, _, ax_h, ax_r = fig.axes[:5]
    gap_lines, v_lines = lines_by_label(ax_gap), lines_by_label(ax_v)
    # the user's gap term is a curve 0.8 v + 2 on the gap panel; no d_safe = 5 line
    np.testing.assert_allclose(gap_lines["gap - 0.8*v >= 2"].get_ydata(), 0.8 * c["v"] + 2)
    assert not any("d_safe" in lab for lab in gap_lines)
    assert not any(np.allclose(ln.get_ydata(), 5.0) for ln in ax_gap.get_lines())
    assert list(v_lines["v <= 38"].get_ydata()) == [38, 38]  # axhline; no v_max = 40
    assert not any("v_max" in lab for lab in v_lines)
    assert "assume vl >= -1" in v_lines
    # headway and TTC panel: gap / v, and gap / (v - vl) while closing (v > vl = 20)
    h = lines_by_label(ax_h)
    np.testing.assert_allclose(h["time headway gap / v"].get_ydata(), c["gap"] / c["v"])
    closing = c["v"] > c["vl"]
    ttc = h["time to collision gap / (v - vl)"].get_ydata()
    np.testing.assert_allclose(ttc[closing], c["gap"][closing] / (c["v"] - c["vl"])[closing])
    assert np.all(np.isnan(ttc[~closing]))
    # per-predicate robustness lines on the last panel, each with its minimum in the label
    r = lines_by_label(ax_r)
    term = next(lab for lab in r if lab.startswith("gap - 0.8*v >= 2"))
    np.testing.assert_allclose(r[term].get_ydata(), c["gap"] - 0.8 * c["v"] - 2)
    assert f"min {np.min(c['gap'] - 0.8 * c['v'] - 2):.3g}" in term


def test_figure_marks_the_first_violation_on_every_panel(tmp_path):
    d = write_run(tmp_path / "r")
    fig = trajectory_figure(d / "trajectory.csv", json.loads((d / "summary.json").read_text()))
    t17 = 0.2 * 17
    for ax in fig.axes[:5]:
        xs = [ln.get_xdata() for ln in ax.get_lines()]
        assert any(len(x) == 2 and np.allclose(x, t17) for x in xs)  # an axvline at t = 3.4
    assert any(lab.startswith("first violation t = 3.4 s: gap >= 5")
               for lab in lines_by_label(fig.axes[0]))


def test_without_phi_the_scenario_settings_are_drawn(tmp_path):
    d = write_run(tmp_path / "r", phi=None)
    fig = trajectory_figure(d / "trajectory.csv", json.loads((d / "summary.json").read_text()))
    assert "d_safe = 5 m" in lines_by_label(fig.axes[0])
    assert "v_max = 40 m/s" in lines_by_label(fig.axes[1])


def test_rhsim_plot_a_users_guarantee_from_a_real_run(tmp_path, capsys):
    scen = tmp_path / "mine.toml"
    scen.write_text('[scenario]\nbase = "follow"\nadversary = "hard-brake"\ngap0 = 20\n\n'
                    '[spec]\nguarantee = "gap >= 8 & v >= 0 & v <= 38"\n')
    out = tmp_path / "run"
    assert main(["run", str(scen), "--controller", "idm", "--steps", "8", "--out", str(out),
                 "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    c = columns(out)
    view = analyse(read_trajectory(out / "trajectory.csv"), s["phi"])
    np.testing.assert_allclose(view.rho_pred["gap >= 8"], c["gap"] - 8, atol=1e-12)
    np.testing.assert_allclose(view.rho_pred["v <= 38"], 38 - c["v"], atol=1e-12)
    assert view.headline[1] == pytest.approx(s["robustness"], abs=1e-9)
    assert (out / "trajectory.png").stat().st_size > 10_000  # drawn by run, as by plot


# ============================================================================ overlay


def three_runs(tmp_path) -> list[Path]:
    return [write_run(tmp_path / "h5", config={"horizon": 5}),
            write_run(tmp_path / "h10", dgap=-1.0, config={"horizon": 10}),
            write_run(tmp_path / "idm", dgap=-0.5, controller="idm", adversary="hard-brake",
                      config={"horizon": None})]


def test_overlay_draws_one_labelled_line_per_run(tmp_path):
    runs = three_runs(tmp_path)
    pairs = [(json.loads((d / "summary.json").read_text()), d / "trajectory.csv") for d in runs]
    fig = overlay_figure(pairs)
    for ax in fig.axes[:4]:  # gap, speed, ego input, robustness so far
        gids = sorted(ln.get_gid() for ln in ax.get_lines()
                      if str(ln.get_gid()).startswith("run:") and ":lead" not in ln.get_gid())
        assert gids == ["run:0", "run:1", "run:2"]
    gap_lines = {ln.get_gid(): ln for ln in fig.axes[0].get_lines()}
    for i, d in enumerate(runs):
        np.testing.assert_allclose(gap_lines[f"run:{i}"].get_ydata(), columns(d)["gap"])
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend[0].startswith("1. rhc H=5 vs worst-case")
    assert legend[1].startswith("2. rhc H=10 vs worst-case")
    assert legend[2].startswith("3. idm vs hard-brake")
    thresholds = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert thresholds == ["gap >= 5"]  # the shared guarantee's threshold, drawn once


def test_labels_name_what_differs_and_identical_runs_are_said(tmp_path):
    a = {"controller": "rhc", "adversary": "worst-case", "seed": 0, "config": {"horizon": 5}}
    b = {**a, "seed": 1}
    assert run_labels([a, b]) == ["rhc H=5 vs worst-case, seed 0",
                                  "rhc H=5 vs worst-case, seed 1"]
    c = {**a, "config": {"horizon": 5, "eps": 0.05}}
    assert run_labels([a, c]) == ["rhc H=5 vs worst-case, eps=None",
                                  "rhc H=5 vs worst-case, eps=0.05"]
    assert run_labels([a, a], ["x", "y"]) == ["rhc H=5 vs worst-case (x)",
                                              "rhc H=5 vs worst-case (y)"]
    r1, r2 = write_run(tmp_path / "one"), write_run(tmp_path / "two", seed=1)
    pairs = [(json.loads((d / "summary.json").read_text()), d / "trajectory.csv")
             for d in (r1, r2)]
    legend = [t.get_text() for t in overlay_figure(pairs).legends[0].get_texts()]
    assert legend[1].endswith("= run 1's trajectory, exactly")


def test_rhsim_plot_overlays_dirs_and_a_sweep_folder(tmp_path, capsys):
    from PIL import Image

    runs = three_runs(tmp_path)
    assert main(["plot", *map(str, runs), "--dpi", "30"]) == 0  # default: next to the runs
    png = tmp_path / "overlay.png"
    assert capsys.readouterr().out.strip() == f"wrote {png}  (3 runs)"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert Image.open(png).size == (450, 330)  # 15 x 11 inches at --dpi 30
    sweep = tmp_path / "sweep"
    (sweep / "episodes").mkdir(parents=True)
    (sweep / "results.csv").write_text("scenario\n")
    for d in runs[:2]:
        write_run(sweep / "episodes" / d.name)
    assert main(["plot", str(sweep), "--dpi", "30"]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {sweep / 'overlay.png'}  (2 runs)"


def cli_error(capsys, argv) -> str:
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert "Traceback" not in err + out and len(err.strip().splitlines()) == 1, err
    return err


def test_rhsim_plot_refuses_a_folder_that_is_not_a_run(tmp_path, capsys):
    run = write_run(tmp_path / "r")
    empty = tmp_path / "empty"
    empty.mkdir()
    err = cli_error(capsys, ["plot", str(run), str(empty)])
    assert f"{empty} is not a run directory: no summary.json" in err
    assert "not a directory" in cli_error(capsys, ["plot", str(run), str(tmp_path / "none")])
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    (sweep / "results.csv").write_text("scenario\n")
    assert "--keep-trajectories" in cli_error(capsys, ["plot", str(sweep)])
    assert "named twice" in cli_error(capsys, ["plot", str(run), str(run)])
    (run / "trajectory.csv").write_text("k,time\n")
    assert "missing column" in cli_error(capsys, ["plot", str(run), str(write_run(
        tmp_path / "r2"))])


# ============================================================================ animation


def road_frames(n=5):
    """Frames like highway-env's 1280x320 render: grey, two lane markings, the ego (green)
    fixed at x 360..409, the lead (blue) 60 m ahead closing to 20 m, and in the last frame a
    released car (purple) far ahead. Returns the frames and the cars' boxes per frame."""
    from scripts.plots.animation import CAR_COLOURS

    frames, boxes = [], []
    for k in range(n):
        f = np.full((320, 1280, 3), 100, np.uint8)
        f[140:142, :] = 255
        f[180:182, :] = 255
        ego = (151, 169, 360, 410)
        lead_x = 410 + int(10 * (60 - 10 * k))  # gap 60 m .. 20 m at 10 px/m
        lead = (151, 169, lead_x, lead_x + 50)
        for (y0, y1, x0, x1), name in ((ego, "ego"), (lead, "lead")):
            f[y0:y1, x0:x1] = CAR_COLOURS[name]
        if k == n - 1:
            f[151:169, 1200:1250] = CAR_COLOURS["other car"]
        frames.append(f)
        boxes.append((ego, lead))
    return frames, boxes


def test_crop_holds_every_car_pixel_and_little_else():
    from scripts.plots.animation import crop_box

    frames, boxes = road_frames()
    y0, y1, x0, x1 = crop_box(frames)
    assert (y1 - y0) % 16 == 0 and (x1 - x0) % 16 == 0
    for cars in boxes:
        for cy0, cy1, cx0, cx1 in cars:
            assert y0 <= cy0 and cy1 <= y1 and x0 <= cx0 and cx1 <= x1
    assert y0 <= 140 and 182 <= y1  # the lane markings
    assert x1 <= 1200  # the other car driving away does not widen the crop
    assert (y1 - y0) <= 320 // 3 and (x1 - x0) < 1280 - 400  # the empty grey is cut
    assert crop_box([np.full((320, 1280, 3), 90, np.uint8)]) == (0, 320, 0, 1280)


def test_animation_frames_keep_the_cars_and_mark_d_safe_behind_the_lead(tmp_path):
    from scripts.plots.animation import (
        Caption,
        animation_frames,
        band_height,
        car_mask,
        crop_box,
        write_gif,
    )

    frames, boxes = road_frames()
    caps = [Caption([f"t = {k * 0.2:.1f} s", "gap"], [(5.0, "gap >= 5")], 10.0)
            for k in range(len(frames))]
    out = animation_frames(frames, caps)
    y0, y1, x0, x1 = crop_box(frames)
    band = band_height(2)
    for f, o, (_ego, lead) in zip(frames, out, boxes, strict=True):
        assert o.shape == (band + y1 - y0, x1 - x0, 3)
        road = o[band:]
        for name in ("ego", "lead"):  # every car pixel of the frame is in the output
            assert car_mask(road, (name,)).sum() == car_mask(f, (name,)).sum() > 0
        x = lead[2] - 50 - x0  # 5 m at 10 px/m behind the lead's rear, in crop coordinates
        assert np.all(road[lead[0] - y0, x - 1:x + 2] == (230, 40, 40))
        assert not np.any(np.all(road[:, : x - 2] == (230, 40, 40), axis=-1))
    assert out[0][band // 2].mean() < 60  # the dark caption band
    gif = write_gif(out, tmp_path / "a.gif")
    import imageio.v2 as imageio

    assert imageio.mimread(gif)[0].shape[:2] == out[0].shape[:2]


def test_overlay_legend_counts_fallback_and_uncertified_steps(tmp_path):
    d = write_run(tmp_path / "r", verdicts={"dominant": 17, "fallback": 3},
                  certified_steps=17, feasible_start=False)
    fig = overlay_figure([(json.loads((d / "summary.json").read_text()), d / "trajectory.csv")])
    text = fig.legends[0].get_texts()[0].get_text()
    assert "fallback 3" in text and "certified 17/20" in text and "no safe start" in text


def test_rhsim_plot_dpi_is_checked(tmp_path, capsys):
    run = write_run(tmp_path / "r")
    for bad, phrase in (("5", "20..600"), ("many", "whole number")):
        with pytest.raises(SystemExit) as exc:
            main(["plot", str(run), "--dpi", bad])
        assert exc.value.code == 2 and phrase in capsys.readouterr().err
