"""Plots from a field map and a GNSS track (#19): assignment against the
generator's truth, the atomic rewrite, ingest, every bad input, GeoJSON /
BrAPI / field-book outputs and the report's field map."""
import copy
import glob
import hashlib
import json
import os
import re
import shutil

import h5py
import numpy as np
import pytest

shapely = pytest.importorskip("shapely")
pyproj = pytest.importorskip("pyproj")
pytest.importorskip("pynmea2")

from cropheight_jax.cli import main  # noqa: E402
from cropheight_jax.io.schema import validate  # noqa: E402
from cropheight_jax.synth import geo as sg  # noqa: E402
from cropheight_jax.synth.depth import SETUPS  # noqa: E402

BRAPI_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__)))), "..", "shared", "brapi")
VIEW = {"wheat_side": sg.SIDE_VIEW_DISTANCE_M, "depth_A": SETUPS["A"]["row_distance_m"]}
LEVER = ",".join(str(v) for v in sg.LEVER_ARM_M)


@pytest.fixture(scope="module")
def geo_field(tmp_path_factory):
    from cropheight_jax.synth.field import make_synthetic_field
    d = tmp_path_factory.mktemp("geo")
    p = make_synthetic_field(d / "f.h5", modality="both", n_plots=3, frames_per_plot=8, seed=3,
                             side_scenes=("wheat",), depth_setups=("A",), side_shape=(64, 96),
                             depth_shape=(48, 64), geo=True)
    with h5py.File(p) as f:
        truth = {s: f["sessions"][s]["plot_index"][()] for s in f["sessions"]}
    return {"path": str(p), "dir": str(d), "map": str(d / "f_map.geojson"), "truth": truth}


def _text(path):
    with open(path, encoding="utf-8") as fh:
        return fh.read()


def _json(path):
    return json.loads(_text(path))


def _sha(path):
    with open(path, "rb") as fh:
        return hashlib.sha256(fh.read()).hexdigest()


def _track(gf, session, ext):
    return os.path.join(gf["dir"], f"f_{session}.{ext}")


def _assign_args(path, session, gf, ext="nmea", *, map_path=None, extra=()):
    return ["assign-plots", path, "--session", session, "--gnss", _track(gf, session, ext),
            "--plot-map", map_path or gf["map"], "--lever-arm-m", LEVER,
            "--view-distance-m", str(VIEW[session]), "--edge-buffer-m", "0.1",
            "--quiet", *extra]


def _scrambled_copy(gf, tmp_path, name="c.h5"):
    """The field with every plot_index set to -1 (so the map must restore it)."""
    out = str(tmp_path / name)
    shutil.copy(gf["path"], out)
    with h5py.File(out, "r+") as f:
        for g in f["sessions"].values():
            g["plot_index"][...] = -1
    return out


@pytest.mark.parametrize("session", ["wheat_side", "depth_A"])
@pytest.mark.parametrize("ext", ["nmea", "csv"])
def test_plot_index_from_map_matches_truth(geo_field, tmp_path, session, ext):
    c = _scrambled_copy(geo_field, tmp_path)
    assert main(_assign_args(c, session, geo_field, ext)) == 0
    truth = geo_field["truth"][session]
    with h5py.File(c) as f:
        g = f["sessions"][session]
        pi = g["plot_index"][()]
        agree = float(np.mean(pi == truth))
        # the rest (none here) may only be frames left out within the edge buffer
        assert np.all(pi[pi != truth] == -1)
        assert int((pi != truth).sum()) <= int(g.attrs["gnss_edge_frames"])
        assert agree >= 0.995
        fq, poor = g["fix_quality"][()], g["poor_fix"][()]
        assert set(np.unique(fq)) == {4, 5}          # RTK fixed and a few float seconds
        assert np.array_equal(poor.astype(bool), fq == 5)
        assert int(g.attrs["gnss_poor_fix_frames"]) == int((fq == 5).sum()) > 0
        assert list(g.attrs["gnss_lever_arm_m"]) == list(sg.LEVER_ARM_M)
        assert g.attrs["gnss_view_right_m"] == VIEW[session]
        assert g.attrs["gnss_crs"] == "EPSG:32616"   # UTM zone from the data
        lat, lon = g["lat"][()], g["lon"][()]
        assert np.all(np.abs(lat - 40.065) < 0.01) and np.all(np.abs(lon + 88.227) < 0.01)
        wkt = [w.decode() if isinstance(w, bytes) else w for w in f["plots/geometry_wkt"][()]]
        assert all(w.startswith("POLYGON") for w in wkt)
        assert list(f["plots/rep"][()]) == [1, 1, 2]
    assert validate(c) == []


def test_view_points_close_to_truth(geo_field):
    """The placement (lever arm, view distance, heading from the track) puts the
    view point within a few centimetres of where the generator put it."""
    from cropheight_jax.io import geo
    with h5py.File(geo_field["path"]) as f:
        ts = f["sessions/depth_A/timestamp_s"][()]
        pidx = f["sessions/depth_A/plot_index"][()]
    tr = sg.session_track(pidx, ts, view_right_m=VIEW["depth_A"], seed=3 * 100 + 1)
    m = geo.read_plot_map(geo_field["map"])
    a = geo.assign_frames(m, geo.read_track(_track(geo_field, "depth_A", "nmea")), ts,
                          placement=geo.Placement(sg.LEVER_ARM_M, 0.0, VIEW["depth_A"]))
    utm = geo.utm_crs(*sg.ORIGIN_LONLAT)
    e, n = pyproj.Transformer.from_crs(geo.WGS84, utm, always_xy=True).transform(
        tr["vp_lon"], tr["vp_lat"])
    err = np.hypot(a.easting_m - e, a.northing_m - n)
    rtk = ~a.poor_fix
    assert np.median(err[rtk]) < 0.05 and err.max() < 0.25


def test_map_in_a_projected_crs_and_geopackage(geo_field, tmp_path):
    """A GeoJSON declaring a UTM CRS, and a GeoPackage (pyogrio), give the same plots."""
    pyogrio = pytest.importorskip("pyogrio")
    from cropheight_jax.io import geo
    fc = _json(geo_field["map"])
    tr = pyproj.Transformer.from_crs("OGC:CRS84", "EPSG:32616", always_xy=True)
    utm = copy.deepcopy(fc)
    utm["crs"] = {"type": "name", "properties": {"name": "urn:ogc:def:crs:EPSG::32616"}}
    for feat in utm["features"]:
        ring = np.array(feat["geometry"]["coordinates"][0])
        x, y = tr.transform(ring[:, 0], ring[:, 1])
        feat["geometry"]["coordinates"] = [np.column_stack([x, y]).tolist()]
    p = tmp_path / "utm.geojson"
    p.write_text(json.dumps(utm))
    ref = geo.read_plot_map(geo_field["map"])
    got = geo.read_plot_map(str(p))
    assert got.plot_ids == ref.plot_ids
    assert all(a.equals_exact(b, 1e-7) for a, b in zip(got.geoms, ref.geoms))
    geoms = shapely.to_wkb(shapely.from_geojson([json.dumps(f["geometry"]) for f in utm["features"]]))
    gpkg = str(tmp_path / "plots.gpkg")
    import pyogrio.raw
    pyogrio.raw.write(gpkg, geoms, [np.array(ref.plot_ids, object),
                                np.array(list(ref.columns["genotype"]), object)],
                  ["plot_id", "genotype"], geometry_type="Polygon", crs="EPSG:32616",
                  driver="GPKG")
    g2 = geo.read_plot_map(gpkg)
    assert g2.plot_ids == ref.plot_ids
    assert list(g2.columns["genotype"]) == list(ref.columns["genotype"])
    assert all(a.equals_exact(b, 1e-7) for a, b in zip(g2.geoms, ref.geoms))


def test_ingest_with_map_and_track(geo_field, tmp_path):
    """ingest --plot-map --gnss: side images with POSIX timestamps get the true plots."""
    import cv2
    with h5py.File(geo_field["path"]) as f:
        g = f["sessions/wheat_side"]
        rgb, ts = g["rgb"][()], g["timestamp_s"][()]
        cal = {k: float(g.attrs[k]) for k in ("mm_per_px", "ground_row_px")}
    d = tmp_path / "imgs"
    d.mkdir()
    for i, im in enumerate(rgb):
        cv2.imwrite(str(d / f"img{i}.png"), im[..., ::-1])
    (tmp_path / "t.csv").write_text("timestamp_s\n" + "\n".join(f"{t:.3f}" for t in ts) + "\n")
    out = str(tmp_path / "new.h5")
    rc = main(["ingest", out, "--session", "s1", "--date", "2026-07-01", "--side-images", str(d),
               "--timestamps", str(tmp_path / "t.csv"), "--mm-per-px", str(cal["mm_per_px"]),
               "--ground-row-px", str(cal["ground_row_px"]), "--plot-map", geo_field["map"],
               "--gnss", _track(geo_field, "wheat_side", "nmea"), "--lever-arm-m", LEVER,
               "--view-distance-m", str(VIEW["wheat_side"]), "--edge-buffer-m", "0.1",
               "--quiet"])
    assert rc == 0
    with h5py.File(out) as f:
        assert np.array_equal(f["sessions/s1/plot_index"][()], geo_field["truth"]["wheat_side"])
        assert [x.decode() for x in f["plots/plot_id"][()]] == ["P001", "P002", "P003"]
        assert "fix_quality" in f["sessions/s1"]
    assert validate(out) == []


# ----------------------------------------------------------------------------- bad inputs
def _edit_map(gf, tmp_path, fn):
    fc = _json(gf["map"])
    fn(fc)
    p = tmp_path / "bad_map.geojson"
    p.write_text(json.dumps(fc))
    return str(p)


def _edit_track(gf, tmp_path, fn, session="depth_A"):
    lines = _text(_track(gf, session, "csv")).splitlines()
    p = tmp_path / "bad_track.csv"
    p.write_text("\n".join(fn(lines)) + "\n")
    return str(p)


def _shift(fc, k, du):
    ring = fc["features"][k]["geometry"]["coordinates"][0]
    fc["features"][k]["geometry"]["coordinates"][0] = [[x + du, y] for x, y in ring]


BAD = {
    "track_short": ("track", lambda gf, t: _edit_track(gf, t, lambda ls: ls[:len(ls) // 2]),
                    r"does not cover \d+ of \d+ frames"),
    "other_clock": ("track", lambda gf, t: _edit_track(
        gf, t, lambda ls: [ls[0]] + [re.sub(r"^(\d+\.\d+)", lambda m: f"{float(m[1]) - 86400:.3f}",
                                            x) for x in ls[1:]]),
                    r"do not overlap .*another clock"),
    "no_id_field": ("map", lambda gf, t: _edit_map(
        gf, t, lambda fc: fc["features"][1]["properties"].pop("plot_id")),
                    r"feature 1 has no 'plot_id' property"),
    "duplicate_ids": ("map", lambda gf, t: _edit_map(
        gf, t, lambda fc: fc["features"][2]["properties"].update(plot_id="P001")),
                      r"duplicate plot id 'P001'"),
    "overlap": ("map", lambda gf, t: _edit_map(gf, t, lambda fc: _shift(fc, 1, -0.00002)),
                r"plots 'P001' and 'P002' overlap"),
    "bad_crs": ("map", lambda gf, t: _edit_map(
        gf, t, lambda fc: fc.update(crs={"type": "name", "properties": {"name": "EPSG:999999"}})),
                r"cannot read the plot map's CRS 'EPSG:999999'"),
    "not_geojson": ("map", lambda gf, t: str((t / "x.geojson").write_text("{\"type\": 1}") and
                                             t / "x.geojson"),
                    r"expected a GeoJSON FeatureCollection"),
    "bad_nmea": ("track", lambda gf, t: str((t / "x.nmea").write_text(
        "$GNGGA,100000.00,4003.91,N,08813.63,W,4,18,0.6,221.4,M,-33.1,M,1.0,0000*00\n") and
        t / "x.nmea"), r"line 1: bad NMEA sentence"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_is_one_line_exit_2_file_unchanged(geo_field, tmp_path, capsys, case):
    kind, make, pattern = BAD[case]
    bad = make(geo_field, tmp_path)
    c = _scrambled_copy(geo_field, tmp_path)
    before = _sha(c)
    args = _assign_args(c, "depth_A", geo_field)
    i = args.index("--gnss" if kind == "track" else "--plot-map") + 1
    args[i] = bad
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("error: ")
    assert bad in err, err
    assert re.search(pattern, err), err
    assert _sha(c) == before
    assert not glob.glob(os.path.join(os.path.dirname(c), ".c.h5.*"))


def test_bad_ingest_input_writes_nothing(geo_field, tmp_path, capsys):
    out = tmp_path / "never.h5"
    rc = main(["ingest", str(out), "--session", "s", "--date", "2026-07-01", "--side-images",
               str(tmp_path), "--mm-per-px", "1", "--ground-row-px", "10",
               "--plot-map", str(tmp_path / "missing.geojson"),
               "--gnss", _track(geo_field, "wheat_side", "nmea")])
    assert rc == 2 and not out.exists()
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "missing.geojson" in err


def test_without_the_gis_extra(geo_field, tmp_path, capsys, monkeypatch):
    import sys
    monkeypatch.setitem(sys.modules, "shapely", None)
    c = _scrambled_copy(geo_field, tmp_path)
    assert main(_assign_args(c, "depth_A", geo_field)) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "cropheight-jax[gis]" in err


# ----------------------------------------------------------------------------- outputs
@pytest.fixture(scope="module")
def results(geo_field, tmp_path_factory):
    """The side session processed with the true plot_index and with the map's."""
    from cropheight_jax.engine.run import process_season
    d = tmp_path_factory.mktemp("geo_res")
    c = str(d / "assigned.h5")
    shutil.copy(geo_field["path"], c)
    with h5py.File(c, "r+") as f:
        f["sessions/wheat_side/plot_index"][...] = -1
    assert main(_assign_args(c, "wheat_side", geo_field)) == 0
    ref = process_season(geo_field["path"], str(d / "truth_res"), sessions=["wheat_side"],
                         progress=False)
    got = process_season(c, str(d / "map_res"), sessions=["wheat_side"], progress=False)
    return {"ref": ref, "got": got, "dir": str(d / "map_res"), "field": c}


def test_plot_tables_equal_with_true_plot_index(results):
    from cropheight_jax.io.results import PLOT_HEIGHT_COLUMNS
    ref, got = results["ref"].rows, results["got"].rows
    assert len(ref) == len(got) == 3
    for a, b in zip(ref, got):
        for k in PLOT_HEIGHT_COLUMNS + ("n_frames", "truth_mean_m", "block"):
            assert a[k] == b[k] or (a[k] != a[k] and b[k] != b[k]), k
        assert b["geometry_wkt"].startswith("POLYGON") and b["rep"] in (1, 2)


def test_geojson_reads_back_with_the_same_values(results):
    pyogrio = pytest.importorskip("pyogrio")
    import pyogrio.raw
    path = os.path.join(results["dir"], "plot_heights.geojson")
    fc = _json(path)
    rows = {r["plot_id"]: r for r in results["got"].rows}
    assert len(fc["features"]) == 3
    for feat in fc["features"]:
        p = feat["properties"]
        r = rows[p["plot_id"]]
        geom = shapely.geometry.shape(feat["geometry"])
        assert geom.equals_exact(shapely.from_wkt(r["geometry_wkt"]), 1e-9)
        assert p["wheat_side.color.mean_m"] == r["mean_m"]
        assert p["wheat_side.color.n"] == r["n"]
        assert p["wheat_side.color.qa_flags"] == r["qa_flags"]
        assert p["genotype"] == r["genotype"]
    meta, _, wkb, fields = pyogrio.raw.read(path)
    names = list(meta["fields"])
    ids = list(fields[names.index("plot_id")])
    means = fields[names.index("wheat_side.color.mean_m")]
    for pid, m, g in zip(ids, means, shapely.from_wkb(wkb)):
        assert m == pytest.approx(rows[pid]["mean_m"], rel=1e-12)
        assert g.equals_exact(shapely.from_wkt(rows[pid]["geometry_wkt"]), 1e-9)


def _brapi_validator():
    jsonschema = pytest.importorskip("jsonschema")
    yaml = pytest.importorskip("yaml")
    if not os.path.isdir(BRAPI_DIR):
        pytest.skip(f"BrAPI schema folder {BRAPI_DIR} is absent")
    schemas = {}
    for p in glob.glob(os.path.join(BRAPI_DIR, "*.yaml")):
        schemas.update(yaml.safe_load(_text(p))["components"]["schemas"])
    root = {"components": {"schemas": schemas},
            "$ref": "#/components/schemas/ObservationNewRequest"}
    return jsonschema.Draft7Validator(root, format_checker=jsonschema.FormatChecker())


def test_export_brapi_validates_and_fieldbook(results, tmp_path, capsys):
    v = _brapi_validator()
    out_json, out_csv = str(tmp_path / "obs.json"), str(tmp_path / "obs.csv")
    cfg = tmp_path / "b.toml"
    cfg.write_text('[brapi]\nobservation_variable_db_id = "CO_321:0000018"\n'
                   'study_db_id = "trial-7"\n')
    assert main(["export", results["dir"], "--brapi", out_json, "--fieldbook", out_csv,
                 "--config", str(cfg)]) == 0
    obs = _json(out_json)
    rows = {r["plot_id"]: r for r in results["got"].rows}
    assert len(obs) == 3
    for o in obs:
        errors = list(v.iter_errors(o))
        assert not errors, errors[0].message
        r = rows[o["observationUnitDbId"]]
        assert o["value"] == f"{r['mean_m']:.4f}" and o["germplasmName"] == r["genotype"]
        assert o["studyDbId"] == "trial-7" and o["observationVariableDbId"] == "CO_321:0000018"
        assert o["additionalInfo"]["n"] == str(r["n"])
        assert o["additionalInfo"]["qa_flags"] == r["qa_flags"]
        assert o["observationTimeStamp"].startswith("2026-07-01T10:00:")  # the frames' times
        assert o["geoCoordinates"]["geometry"]["type"] == "Point"
    bad = dict(obs[0], value=1.5)   # the validator does check
    assert list(v.iter_errors(bad))
    import csv
    fb = list(csv.DictReader(_text(out_csv).splitlines()))
    assert [r["plot_id"] for r in fb] == [o["observationUnitName"] for o in obs]
    assert set(fb[0]) == {"plot_id", "trait", "value", "timestamp", "session", "method", "n",
                          "qa_flags"}


def test_export_bad_inputs(results, tmp_path, capsys):
    assert main(["export", str(tmp_path / "nothing"), "--brapi", str(tmp_path / "o.json")]) == 2
    assert main(["export", results["dir"]]) == 2
    assert main(["export", results["dir"], "--brapi", str(tmp_path / "o.json"),
                 "--method", "nope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(e.startswith("error: ") for e in err)
    assert not (tmp_path / "o.json").exists()


def test_report_field_map_loads_without_network(results, tmp_path):
    pytest.importorskip("matplotlib")
    from cropheight_jax.report import write_report
    html = write_report(results["dir"], out_html=str(tmp_path / "r" / "index.html"))
    text = _text(html)
    assert "Field map" in text and "field-map" in text
    assert not re.search(r"(src|href)\s*=\s*[\"']?(https?:)?//", text, re.I)
    assert not re.search(r"url\(\s*[\"']?(https?:)?//", text, re.I)
    srcs = re.findall(r"<img[^>]*src=\"([^\"]+)\"", text)
    assert any("field-map" in s for s in srcs)
    for s in srcs:
        assert os.path.isfile(os.path.join(os.path.dirname(html), s)), s


def test_field_map_marks_flagged_plots():
    pytest.importorskip("matplotlib")
    from cropheight_jax.report import fieldmap
    sq = lambda x: {"type": "Polygon", "coordinates": [[[x, 40], [x + 1e-5, 40],
                                                        [x + 1e-5, 40.00001], [x, 40]]]}
    fc = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "geometry": sq(-88.0), "properties": {
            "plot_id": "a", "s.color.mean_m": 0.5, "s.color.n": 3, "s.color.qa_flags": ""}},
        {"type": "Feature", "geometry": sq(-87.99998), "properties": {
            "plot_id": "b", "s.color.mean_m": 0.7, "s.color.n": 1,
            "s.color.qa_flags": "few_frames"}}]}
    layers, plots = fieldmap.map_layers(fc)
    assert layers == [("s", "color")]
    assert [p["values"]["s"][1] for p in plots] == ["", "few_frames"]
    fig = fieldmap.plot_field_map(fc)
    ax = fig.axes[0]
    assert [p.get_hatch() for p in ax.patches] == [None, "//"]
    assert any(t.get_text() == "!" for t in ax.texts)


def test_csv_track_in_utm_with_logged_heading(geo_field, tmp_path, capsys):
    """easting/northing in a CRS given by --gnss-crs, and a logged heading_deg."""
    import csv
    rows = list(csv.DictReader(_text(_track(geo_field, "depth_A", "csv")).splitlines()))
    tr = pyproj.Transformer.from_crs("OGC:CRS84", "EPSG:32616", always_xy=True)
    e, n = tr.transform([float(r["lon"]) for r in rows], [float(r["lat"]) for r in rows])
    head = np.degrees(np.arctan2(np.gradient(e), np.gradient(n))) % 360
    lines = ["time_s,easting,northing,fix_quality,heading_deg"] + [
        f"{r['time_s']},{x:.4f},{y:.4f},{r['fix_quality']},{h:.2f}"
        for r, x, y, h in zip(rows, e, n, head)]
    p = tmp_path / "utm_track.csv"
    p.write_text("\n".join(lines) + "\n")
    c = _scrambled_copy(geo_field, tmp_path)
    args = _assign_args(c, "depth_A", geo_field)
    args[args.index("--gnss") + 1] = str(p)
    assert main(args) == 2                      # easting/northing need their CRS
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--gnss-crs" in err and str(p) in err
    assert main(args + ["--gnss-crs", "EPSG:32616"]) == 0
    with h5py.File(c) as f:
        pi = f["sessions/depth_A/plot_index"][()]
        assert f["sessions/depth_A"].attrs["gnss_heading"] == "logged"
    assert np.mean(pi == geo_field["truth"]["depth_A"]) >= 0.995
