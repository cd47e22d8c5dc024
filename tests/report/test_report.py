"""The season report: built from a real run of a tiny synthetic field.

Checks that the page is self-contained (only local files, no network), that
every figure is a valid PNG of sensible size, that the figures' data agree
with the output tables, and the error paths of the CLI.
"""
import csv
import html
import html.parser
import json
import math
import os
import shutil
import sys
import warnings

import numpy as np
import pytest

pytest.importorskip("matplotlib")

import cropheight_jax as ch  # noqa: E402
from cropheight_jax.engine.run import MissingDataWarning  # noqa: E402
from cropheight_jax.report import build, data, report_main, write_report  # noqa: E402

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """A tiny field (2 plots; side wheat + rice, depth A) processed by the engine."""
    base = tmp_path_factory.mktemp("report")
    field = ch.make_synthetic_field(base / "field.h5", modality="both", n_plots=2,
                                    frames_per_plot=6, seed=5, side_scenes=("wheat", "rice"),
                                    depth_setups=("A",), side_shape=(270, 480),
                                    depth_shape=(240, 320))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MissingDataWarning)   # data-dependent, not tested here
        res = ch.process_season(field, str(base / "out"), progress=False)
    return {"field": str(field), "out": res.out_dir}


@pytest.fixture(scope="module")
def report(results):
    path = write_report(results["out"])
    return path


class _Refs(html.parser.HTMLParser):
    """Every src / href attribute of a page, and the rows of each table by id."""

    def __init__(self):
        super().__init__()
        self.refs, self.tags = [], []
        self.table_rows: dict = {}
        self._table = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.tags.append(tag)
        for k in ("src", "href", "data", "poster", "srcset"):
            if k in a:
                self.refs.append((tag, k, a[k]))
        if tag == "table":
            self._table = a.get("id")
            self.table_rows.setdefault(self._table, 0)
        if tag == "tr" and self._table is not None:
            self.table_rows[self._table] += 1

    def handle_endtag(self, tag):
        if tag == "table":
            self._table = None


def _parse(path):
    p = _Refs()
    with open(path, encoding="utf-8") as fh:
        p.feed(fh.read())
    return p


def _check_png(path):
    with open(path, "rb") as fh:
        raw = fh.read()
    assert raw[:8] == PNG_MAGIC, path
    import matplotlib.image as mpimg
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200, (path, img.shape)
    assert 3_000 < len(raw) < 800_000, (path, len(raw))
    assert np.ptp(img[..., :3]) > 0, f"{path} is blank"
    return img


def test_page_references_only_local_files(report):
    assert report.endswith(os.path.join("report", "index.html"))
    refs = _parse(report)
    assert refs.refs, "the page references no figure"
    assert "link" not in refs.tags
    folder = os.path.dirname(report)
    for tag, attr, value in refs.refs:
        assert "://" not in value and not value.startswith("//"), (tag, attr, value)
        if value.startswith("#"):
            continue
        assert not value.startswith("/"), value                     # relative: folder moves
        assert os.path.isfile(os.path.join(folder, value)), value
    with open(report, encoding="utf-8") as fh:
        text = fh.read()
    assert "http://" not in text and "https://" not in text
    assert "<script src" not in text


def test_figures_are_valid_pngs(report):
    folder = os.path.dirname(report)
    refs = {v for t, k, v in _parse(report).refs if t == "img"}
    files = {f for f in os.listdir(folder) if f.endswith(".png")}
    assert refs == files                                           # nothing stale, nothing missing
    for f in files:
        _check_png(os.path.join(folder, f))
    kinds = ["growth", "hist-wheat_side", "hist-rice_side", "hist-depth_A",
             "side-frames-wheat_side", "side-trend-rice_side", "depth-registered-depth_A"]
    for k in kinds:
        assert any(f"-{k}" in f for f in files), (k, sorted(files))
    # depth frames: sampled, or drawn first as a flagged plot's (this tiny field's plots
    # hold too few plants: few_plants), and then not drawn again
    assert any("-depth-frame-depth_A" in f or "-qa-flagged-depth_A-" in f for f in files), \
        sorted(files)


def test_plot_table_has_every_row(results, report):
    with open(os.path.join(results["out"], "plot_heights.csv"), newline="") as fh:
        rows = list(csv.DictReader(fh))
    refs = _parse(report)
    assert refs.table_rows["plots"] == len(rows) + 1               # + header row
    with open(report, encoding="utf-8") as fh:
        text = fh.read()
    for r in rows:
        assert r["plot_id"] in text and r["genotype"] in text
    with open(os.path.join(results["out"], "run.json")) as fh:
        run = json.load(fh)
    assert run["cropheight_jax_version"] in text


def test_histograms_match_the_tables(results):
    d = data.load(results["out"])
    n_of = {(r["session"], r["plot_id"], r["method"]): r["n"] for r in d.rows}
    with ch.open_season(results["field"]) as season:
        for s in d.sessions:
            # private: the panels' data is the unit; the public output is the HTML page
            panels = build._hist_panels(d, s)
            assert len(panels) == len({k[1] for k in n_of if k[0] == s.name})
            ss = season.sessions[s.name]
            for p in panels:
                pid = p["plot_id"]
                assert set(p["methods"]) == {k[2] for k in n_of if k[:2] == (s.name, pid)
                                             and n_of[k] > 0}
                for method, (edges, counts) in p["methods"].items():
                    assert counts.sum() == n_of[(s.name, pid, method)]
                    assert len(edges) == len(counts) + 1
                    np.testing.assert_allclose(np.diff(edges), d.config.engine.hist_bin_m,
                                               rtol=1e-9)
                plot = d.plot_ids.index(pid)
                if s.modality == "side_rgb":
                    want = ss.truth("height_m")[ss.plot_index == plot]
                else:
                    want = ss.truth("plant_height_m")[ss.truth("plant_plot_index") == plot]
                np.testing.assert_array_equal(p["truth"], want)


def test_registered_counts_match_the_table(results):
    d = data.load(results["out"])
    s = next(s for s in d.sessions if s.modality == "depth")
    panels = build.registered_panels(d, s, data.runs_of(s.plot_index))
    table = {r["plot_id"]: r["plant_count"] for r in d.rows
             if r["session"] == s.name and r["method"] == "registered"}
    assert {p["plot_id"]: p["plant_count"] for p in panels} == table
    for p in panels:
        assert len(p["plant_x"]) == len(p["plant_h"]) > 0
        assert len(p["plant_x"]) + len(p["hidden_x"]) == p["plant_count"]
        assert len(p["hidden_bound"]) == len(p["hidden_x"])
        assert p["truth_x"] is not None and len(p["truth_x"]) > 0


def test_inline_page_is_one_file(results, tmp_path):
    out = tmp_path / "one.html"
    path = write_report(results["out"], out_html=str(out), inline=True)
    assert path == str(out)
    assert os.listdir(tmp_path) == ["one.html"]
    refs = [v for t, k, v in _parse(path).refs if t == "img"]
    assert refs and all(v.startswith("data:image/png;base64,") for v in refs)
    import base64
    raw = base64.b64decode(refs[0].split(",", 1)[1])
    assert raw[:8] == PNG_MAGIC


def test_without_the_season_file(results, tmp_path):
    """A results directory whose input is gone: tables and per-frame figures only."""
    out = tmp_path / "moved"
    out.mkdir()
    for f in ("run.json", "plot_heights.csv", "plot_histograms.csv", "frames.h5"):
        shutil.copy(os.path.join(results["out"], f), out / f)
    run = json.loads((out / "run.json").read_text())
    run["input"]["path"] = str(tmp_path / "gone.h5")
    (out / "run.json").write_text(json.dumps(run))
    stale = out / "report" / "index-fig-99-old.png"
    stale.parent.mkdir()
    stale.write_bytes(b"old")
    path = write_report(str(out))
    files = os.listdir(os.path.dirname(path))
    assert "index-fig-99-old.png" not in files
    assert not any("side-frames" in f or "depth-frame" in f for f in files)
    assert any("side-trend" in f for f in files) and any("growth" in f for f in files)
    with open(path, encoding="utf-8") as fh:
        text = fh.read()
    assert "season file not found" in text
    for f in files:
        if f.endswith(".png"):
            _check_png(os.path.join(os.path.dirname(path), f))
    # an explicit --field that does not exist is a user error
    with pytest.raises(ch.CropHeightError, match="no such season file"):
        write_report(str(out), field_path=str(tmp_path / "gone.h5"))


def test_missing_matplotlib_is_one_line(results, monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(ch.CropHeightError) as e:
        write_report(results["out"], out_html=str(tmp_path / "x.html"))
    msg = str(e.value)
    assert "pip install 'cropheight-jax[report]'" in msg and "\n" not in msg
    assert not os.path.exists(tmp_path / "x.html")


def test_report_main(results, tmp_path, capsys):
    assert report_main([str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "no such results directory" in err and "\n" not in err
    (tmp_path / "empty").mkdir()
    assert report_main([str(tmp_path / "empty")]) == 2
    assert "run.json" in capsys.readouterr().err
    out = tmp_path / "r" / "page.html"
    assert report_main([results["out"], "--out", str(out), "--quiet"]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    assert any(f.startswith("page-fig-") for f in os.listdir(out.parent))


# ----------------------------------------------------------------------------- helpers
def test_genotype_stats_pool_like_concatenated_samples():
    rng = np.random.default_rng(0)
    samples = {("s1", "P1"): rng.normal(1.0, 0.1, 7), ("s1", "P2"): rng.normal(1.2, 0.2, 4),
               ("s1", "P3"): np.array([0.9]), ("s2", "P1"): rng.normal(1.5, 0.1, 5)}
    rows = []
    for (sess, pid), x in samples.items():
        rows.append({"session": sess, "date": {"s1": "2026-07-01", "s2": "2026-07-09"}[sess],
                     "method": "color", "plot_id": pid, "genotype": "G" if pid != "P2" else "H",
                     "n": len(x), "mean_m": float(x.mean()),
                     "std_m": float(x.std(ddof=1)) if len(x) > 1 else math.nan,
                     "truth_mean_m": 1.0})
    st = data.genotype_stats(rows)["color"]
    g = np.concatenate([samples[("s1", "P1")], samples[("s1", "P3")]])
    (d1, s1, m1, sd1, t1), (d2, s2, m2, sd2, t2) = st["G"]
    assert (d1, s1, d2, s2) == ("2026-07-01", "s1", "2026-07-09", "s2")
    np.testing.assert_allclose([m1, sd1], [g.mean(), g.std(ddof=1)], rtol=1e-12)
    np.testing.assert_allclose([m2, sd2], [samples[("s2", "P1")].mean(),
                                           samples[("s2", "P1")].std(ddof=1)], rtol=1e-12)
    assert t1 == 1.0 and len(st["H"]) == 1


def test_error_summary():
    rows = [{"session": "a", "method": "color", "mean_m": 1.1, "truth_mean_m": 1.0},
            {"session": "a", "method": "color", "mean_m": 0.7, "truth_mean_m": 0.8},
            {"session": "a", "method": "color", "mean_m": math.nan, "truth_mean_m": 0.8},
            {"session": "b", "method": "frames", "mean_m": 2.0, "truth_mean_m": math.nan}]
    (e,) = data.error_summary(rows)
    assert e["plots"] == 2
    np.testing.assert_allclose([e["mae_m"], e["bias_m"]], [0.1, 0.0], atol=1e-12)
    np.testing.assert_allclose(e["mape_pct"], 100 * (0.1 / 1.0 + 0.1 / 0.8) / 2)


def test_missing_reasons():
    pi = np.array([-1, 0, 0, 1, 1, -1], np.int32)
    h = np.array([np.nan, 1.0, np.nan, 1.0, np.nan, 0.5], np.float32)
    r = data.missing_reasons("side_rgb", {"height_m": h}, pi)
    assert [(x["count"], x["frames"]) for x in r] == [(2, [2, 4]), (1, [0])]
    c = np.full((6, 4), np.nan, np.float32)
    c[1:4] = 1.0
    zf = np.array([np.nan, 1, 1, 1, 1, 1], np.float32)
    npk = np.array([0, 2, 0, 1, 0, 0], np.int32)
    r = data.missing_reasons("depth", {"contour_m": c, "front_row_z_m": zf, "n_peaks": npk}, pi)
    got = {x["reason"].split(" (")[0]: x["frames"] for x in r}
    assert got["no measurement in the front-row band"] == [4]
    assert got["empty contour, alley frames"] == [0, 5]
    assert got["contour but no peak in the frame's strip"] == [2]
    assert "no front row found" not in got          # frame 0 is an alley frame


def test_runs_and_sampling():
    pi = np.array([-1, 0, 0, 0, -1, 1, 1, 0], np.int32)
    assert data.runs_of(pi) == [(0, 1, 4), (1, 5, 7), (0, 7, 8)]
    assert data.runs_of(np.zeros(0, np.int32)) == []
    idx = data.sample_frames(pi, len(pi), 3)
    assert len(idx) == 3 and np.all(pi[idx] >= 0) and np.all(np.diff(idx) > 0)
    assert list(data.sample_frames(None, 3, 5)) == [0, 1, 2]
    assert len(data.sample_frames(pi, len(pi), 0)) == 0


# ----------------------------------------------------------------------------- quality flags
RESULT_FILES = ("run.json", "plot_heights.csv", "plot_histograms.csv", "frames.h5")


def _copy_results(results, dest):
    dest.mkdir()
    for f in RESULT_FILES:
        shutil.copy(os.path.join(results["out"], f), dest / f)
    return dest


def _read_table(path):
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        return list(reader.fieldnames), list(reader)


def _write_table(path, cols, rows):
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, cols)
        w.writeheader()
        w.writerows(rows)


class _Cells(html.parser.HTMLParser):
    """The rows of one table: ``[(tr class, [cell text, ...])]``, header row first."""

    def __init__(self, table_id):
        super().__init__()
        self.id, self.rows, self._in, self._cell = table_id, [], False, None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table":
            self._in = a.get("id") == self.id
        elif self._in and tag == "tr":
            self.rows.append((a.get("class"), []))
        elif self._in and tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag):
        if tag == "table":
            self._in = False
        elif self._in and tag in ("td", "th") and self._cell is not None:
            self.rows[-1][1].append("".join(self._cell).strip())
            self._cell = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def _table_cells(text, table_id):
    p = _Cells(table_id)
    p.feed(text)
    return p.rows


def _section(text, sid):
    i = text.index(f'<section id="{sid}">')
    return text[i:text.index("</section>", i)]


def _captions(text):
    """``{figure file: caption}`` of a page."""
    import re
    return {m.group(1): html.unescape(m.group(2)) for m in re.finditer(
        r'<img src="([^"]+)"[^>]*><figcaption>(.*?)</figcaption>', text)}


def test_unflagged_report_says_so(results, report):
    _, rows = _read_table(os.path.join(results["out"], "plot_heights.csv"))
    with open(report, encoding="utf-8") as fh:
        qa_sec = _section(fh.read(), "qa-flags")
    if any(r.get("qa_flags") for r in rows):     # the engine flagged something itself
        assert "are flagged" in qa_sec
    else:
        assert "No plot row is flagged" in qa_sec and "are flagged" not in qa_sec


def test_qa_flags_in_the_report(results, tmp_path, monkeypatch):
    """Flags injected into a copy of the results: summary, marked rows, flagged frames."""
    from cropheight_jax.engine import qa
    names = list(qa.FLAGS)                     # whatever the registry holds today
    a, b, c = names[0], names[1 % len(names)], names[2 % len(names)]
    out = _copy_results(results, tmp_path / "flagged")
    cols, rows = _read_table(out / "plot_heights.csv")
    assert "qa_flags" in cols
    run = json.loads((out / "run.json").read_text())
    side = sorted(s for s, i in run["sessions"].items() if i["modality"] == "side_rgb")[0]
    depth = next(s for s, i in run["sessions"].items() if i["modality"] == "depth")
    side_pids = [r["plot_id"] for r in rows if r["session"] == side]
    depth_pids = list(dict.fromkeys(r["plot_id"] for r in rows if r["session"] == depth))
    want = {}                                  # (session, method, plot) -> flags
    for r in rows:
        key = (r["session"], r["method"], r["plot_id"])
        if r["session"] == side and r["plot_id"] == side_pids[-1]:
            want[key] = [b, "zz_unknown_flag"]
        elif r["session"] == depth and r["method"] == "frames":
            want[key] = [a]
        elif r["session"] == depth and r["plot_id"] == depth_pids[0]:
            want[key] = [c]
        r["qa_flags"] = ";".join(want.get(key, []))
    _write_table(out / "plot_heights.csv", cols, rows)
    for s in run["sessions"]:
        run["sessions"][s]["qa"] = qa.count_flags([r for r in rows if r["session"] == s])
    (out / "run.json").write_text(json.dumps(run))
    # the figures under test only: no sampled frames, one flagged plot per session drawn
    monkeypatch.setattr(build, "MAX_SIDE_FRAMES", 0)
    monkeypatch.setattr(build, "MAX_DEPTH_FRAMES", 0)
    monkeypatch.setattr(build, "MAX_REGISTERED_PLOTS", 0)
    monkeypatch.setattr(build, "MAX_FLAGGED_PLOTS", 1)
    path = write_report(str(out))
    with open(path, encoding="utf-8") as fh:
        text = fh.read()

    # 1. the summary, the page's first section
    assert text.index('<section id="qa-flags">') < text.index('<section id="summary">')
    sec = html.unescape(_section(text, "qa-flags"))
    assert f"{len(want)} of {len(rows)} plot rows are flagged" in sec
    assert "may be wrong" in sec and "without checking" in sec
    count = {}
    for (s, _, _), fl in want.items():
        for n in fl:
            count[(s, n)] = count.get((s, n), 0) + 1
    for (s, n), k in count.items():
        assert f"{n} \u00d7{k}" in sec, (s, n, k)
    no_id = _table_cells(text, None)           # the tables without an id, the flags' among them
    qa_cfg = data.load(str(out)).config.qa
    for n in {n for _, n in count}:
        f = data.flag_info(n)
        assert f.meaning in sec and f.threshold in sec, n
        assert data.threshold_values(f.threshold, qa_cfg) in sec, n
        total = sum(k for (_, m), k in count.items() if m == n)
        assert any(len(cells) == 6 and cells[0] == n and cells[2] == str(total)
                   for _, cells in no_id), n
    assert "not defined by the installed cropheight_jax" in sec   # zz_unknown_flag as itself

    # 2. the plot table marks exactly the flagged rows
    head, *body = _table_cells(text, "plots")
    assert "QA" in head[1]
    ci = {h: i for i, h in enumerate(head[1])}
    assert len(body) == len(rows)
    for cls, cells in body:
        key = (cells[ci["session"]], cells[ci["method"]], cells[ci["plot"]])
        if key in want:
            assert cls == "flagged", key
            assert cells[ci["QA"]] == "\u26a0 " + "; ".join(want[key]), key
        else:
            assert cls is None and cells[ci["QA"]] == "", key

    # 3. a frame of each drawn flagged plot, labelled; the ones left out said
    folder = os.path.dirname(path)
    caps = _captions(text)
    side_fig = [f for f in caps if f"-qa-flagged-{side}" in f]
    depth_fig = [f for f in caps if f"-qa-flagged-{depth}-{depth_pids[0]}" in f]
    assert len(side_fig) == 1 and len(depth_fig) == 1, sorted(caps)
    assert side_pids[-1] in caps[side_fig[0]] and all(n in caps[side_fig[0]]
                                                      for n in want[(side, "color", side_pids[-1])])
    assert depth_pids[0] in caps[depth_fig[0]] and a in caps[depth_fig[0]] \
        and c in caps[depth_fig[0]]
    for f in side_fig + depth_fig:
        _check_png(os.path.join(folder, f))
    assert not any("-depth-frame-" in f or "-side-frames-" in f for f in caps)   # none sampled
    dsec = html.unescape(_section(text, "qa-depth"))
    assert f"{len(depth_pids) - 1} more flagged plot(s) are left out" in dsec
    assert "at most 1 per session" in dsec
    other = [s for s, i in run["sessions"].items() if i["modality"] == "side_rgb" and s != side]
    assert not any(f"-qa-flagged-{s}" in f for s in other for f in caps)


def test_results_without_qa_flags(results, tmp_path):
    """Results written before the flags (no qa_flags column, no qa in run.json) still build."""
    out = _copy_results(results, tmp_path / "old")
    cols, rows = _read_table(out / "plot_heights.csv")
    cols.remove("qa_flags")
    for r in rows:
        r.pop("qa_flags")
    _write_table(out / "plot_heights.csv", cols, rows)
    run = json.loads((out / "run.json").read_text())
    for s in run["sessions"].values():
        s.pop("qa", None)
    run["input"]["path"] = str(tmp_path / "gone.h5")     # no frames: tables and trends only
    (out / "run.json").write_text(json.dumps(run))
    d = data.load(str(out))
    assert not d.has_qa and all(data.row_flags(r) == [] for r in d.rows)
    path = write_report(str(out))
    with open(path, encoding="utf-8") as fh:
        text = fh.read()
    assert "No QA flags in these results" in _section(text, "qa-flags")
    head, *body = _table_cells(text, "plots")
    assert len(body) == len(rows) and "QA" not in head[1] and "qa_flags" not in head[1]
    assert all(cls is None for cls, _ in body)
    assert "qa-flagged" not in text


def test_qa_helpers():
    from cropheight_jax.config import QAConfig
    from cropheight_jax.engine import qa
    n0, n1 = list(qa.FLAGS)[:2]
    rows = [{"session": "s", "method": "frames", "plot_id": "P2", "qa_flags": f"{n1};{n0}"},
            {"session": "s", "method": "registered", "plot_id": "P2", "qa_flags": "new_one"},
            {"session": "s", "method": "frames", "plot_id": "P1", "qa_flags": None},
            {"session": "t", "method": "color", "plot_id": "P1", "qa_flags": n0},
            {"session": "t", "method": "color", "plot_id": "P3"}]
    (p,) = data.flagged_plots(rows, "s")
    assert p["plot_id"] == "P2" and p["flags"] == [n0, n1, "new_one"]
    assert p["by_method"] == {"frames": [n1, n0], "registered": ["new_one"]}
    assert [q["plot_id"] for q in data.flagged_plots(rows, "t")] == ["P1"]
    assert data.row_flags(rows[-1]) == [] and data.row_flags({"qa_flags": 3.0}) == []
    unk = data.flag_info("new_one")
    assert unk.name == "new_one" and "not defined" in unk.meaning
    assert data.flag_info(n0) is qa.FLAGS[n0]
    assert data.threshold_values("x > qa.min_frames or qa.min_valid_frac, qa.min_frames",
                                 QAConfig(min_frames=7)) == "min_frames = 7, min_valid_frac = 0.5"
    assert data.threshold_values("qa.no_such_field", QAConfig()) == ""
    pi = np.array([-1, 0, 0, 0, -1, 1, 1, 0, 0, 0, 0], np.int32)
    assert data.plot_frame(pi, 0) == 9 and data.plot_frame(pi, 1) == 6
    assert data.plot_frame(pi, 2) is None and data.plot_frame(None, 0) is None


def test_session_parameters_name_the_plant_spacing_and_its_source(results, report):
    """The depth session's plant spacing, and whether the file or the configuration gave it
    (this field has no plant_spacing_m attribute: the counts assume the config's)."""
    with open(os.path.join(results["out"], "run.json"), encoding="utf-8") as fh:
        sessions = json.load(fh)["sessions"]
    depth = [n for n, s in sessions.items() if "plant_spacing_m" in s]
    assert depth and all(sessions[n]["plant_spacing_m"]["source"] == "config" for n in depth)
    with open(report, encoding="utf-8") as fh:
        page = fh.read()
    value = sessions[depth[0]]["plant_spacing_m"]["value"]
    assert html.escape(f"{value:g} m, the configuration's (the session has no "
                       f"plant_spacing_m attribute: the plant counts assume it)") in page


def test_session_parameters_give_the_ground_check(results, report):
    """The depth session's ground check: the fitted rig, the calibration's offset at the
    row and which ground the heights were measured above."""
    from cropheight_jax.report import build
    with open(os.path.join(results["out"], "run.json"), encoding="utf-8") as fh:
        sessions = json.load(fh)["sessions"]
    depth = [n for n, s in sessions.items() if "ground_check" in s]
    assert depth
    with open(report, encoding="utf-8") as fh:
        page = fh.read()
    for n in depth:
        g = sessions[n]["ground_check"]
        assert g["ground_plane"] == "calibration"
        text = build._ground_text(g)
        assert f"{100 * g['offset_at_row_m']:+.1f} cm off" in text
        assert text.endswith("heights measured above the calibration's ground")
        assert html.escape(text) in page
        assert f"roll {g['fitted_roll_deg']:+.1f} deg;" in text
        assert f"(flagged beyond {100 * g['offset_limit_m']:.1f} cm)" in text
    fitted = dict(sessions[depth[0]]["ground_check"], ground_plane="fitted")
    assert build._ground_text(fitted).endswith("heights measured above the fitted ground")
    old = {k: v for k, v in fitted.items() if k != "fitted_roll_deg"}     # older run.json
    assert "roll" not in build._ground_text(old)
    assert "flagged beyond" not in build._ground_text(
        {k: v for k, v in old.items() if k != "offset_limit_m"})
    assert build._ground_text({"offset_at_row_m": None}) is None
    assert build._ground_text(None) is None


def test_qa_frames_use_the_ground_the_heights_were_measured_above():
    from types import SimpleNamespace
    from cropheight_jax.report import build
    cal = {"fx": 600.0, "camera_pitch_deg": 45.0, "mast_height_m": 3.2}
    g = {"fitted_camera_pitch_deg": 44.0, "fitted_mast_height_m": 3.15, "ground_plane": "fitted"}
    s = SimpleNamespace(calibration=cal, run={"ground_check": g})
    assert build._measured_calibration(s) == {"fx": 600.0, "camera_pitch_deg": 44.0,
                                              "mast_height_m": 3.15}
    assert cal["mast_height_m"] == 3.2                       # the session's is left alone
    s = SimpleNamespace(calibration=cal, run={"ground_check": dict(g, ground_plane="calibration")})
    assert build._measured_calibration(s) == cal
    s = SimpleNamespace(calibration={}, run={"calibration": cal})
    assert build._measured_calibration(s) == cal
