"""mission.geojson and mission.kml: valid (the ``geojson`` package, a KML 2.2 parser), in WGS-84,
and where report.json says.

The mission result is made here (a track, an estimate with a tilted covariance, obstacles); the
report's lat/lon come from :meth:`Mission.latlon`, the function ``companion run``/``demo`` use.
tests/test_web_browser.py checks the files a real ``companion demo`` wrote as well.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import geojson
import numpy as np
import pymap3d
import pytest

from companion.app.exports import KML_NS, features, to_geojson, to_kml, write_exports
from companion.app.mission import Mission
from companion.app.report import build_report
from companion.app.result import MissionCounters, MissionResult
from companion.config import Config, config_from_dict
from companion.estimation import Estimate

ORIGIN = (46.55, 7.98, 2000.0)  # the mock's default home (sitl-mock --home)
K = f"{{{KML_NS}}}"


def make_result(*, origin: tuple[float, float, float] | None = ORIGIN) -> MissionResult:
    est = Estimate(north_m=-24.9, east_m=15.1, cov=np.array([[0.09, 0.05], [0.05, 0.04]]), n_measurements=120,
                   time_s=60.0, converged=True, rejected=0)
    path = [(0.5 * k, -25.0 * k / 100, 15.0 * math.sin(k / 30)) for k in range(101)]
    return MissionResult(localized=True, time_to_localize_s=50.0, estimate=est, origin_lla=origin,
                         flavour="px4", final_state="DONE", reason="localized", log_dir=Path("logs"),
                         counters=MissionCounters(), transitions=[], path=path, estimates=[],
                         solve_times_s=[0.03])


def make_cfg() -> Config:
    return config_from_dict({"area": {"obstacles": [{"north_m": 10.0, "east_m": -8.0, "radius_m": 3.0},
                                                    {"north_m": -5.0, "east_m": 20.0, "radius_m": 1.5}]}})


def report_for(res: MissionResult, cfg: Config) -> dict[str, Any]:
    """report.json as ``companion run``/``demo`` build it (flight._finish)."""
    assert res.estimate is not None
    lat_lon = Mission.latlon(SimpleNamespace(origin=res.origin_lla), res.estimate.north_m,  # type: ignore[arg-type]
                             res.estimate.east_m)
    return build_report(res, cfg, lat_lon=lat_lon)


def ne_of(lon: float, lat: float, origin: tuple[float, float, float] = ORIGIN) -> tuple[float, float]:
    n, e, _d = pymap3d.geodetic2ned(lat, lon, origin[2], *origin)
    return float(n), float(e)


@pytest.fixture
def written(tmp_path: Path) -> tuple[MissionResult, Config, dict[str, Any], Path]:
    res, cfg = make_result(), make_cfg()
    paths = write_exports(res, cfg, tmp_path)
    assert paths == [tmp_path / "mission.geojson", tmp_path / "mission.kml"]
    return res, cfg, report_for(res, cfg), tmp_path


def by_kind(fc: Any, kind: str) -> list[Any]:
    return [f for f in fc["features"] if f["properties"]["kind"] == kind]


def test_geojson_is_valid(written: Any) -> None:
    _res, _cfg, _report, out = written
    fc = geojson.loads((out / "mission.geojson").read_text(encoding="utf-8"))
    assert fc.is_valid, fc.errors()
    assert fc.errors() == []
    assert isinstance(fc, geojson.FeatureCollection)
    for f in fc["features"]:
        assert f.is_valid, (f["properties"]["kind"], f.errors())
    kinds = sorted(f["properties"]["kind"] for f in fc["features"])
    assert kinds == ["estimate", "obstacle", "obstacle", "search_area", "sigma_ellipse", "track"]


def test_geojson_estimate_is_within_a_centimetre_of_the_report(written: Any) -> None:
    """Read with json: ``geojson.loads`` rounds positions to 6 decimals (11 cm of latitude), the
    file keeps every digit."""
    _res, _cfg, report, out = written
    fc = json.loads((out / "mission.geojson").read_text(encoding="utf-8"))
    (pt,) = by_kind(fc, "estimate")
    assert pt["geometry"]["type"] == "Point"
    lon, lat = pt["geometry"]["coordinates"]
    r = report["estimate"]
    n, e, _d = pymap3d.geodetic2ned(lat, lon, ORIGIN[2], r["lat"], r["lon"], ORIGIN[2])
    assert math.hypot(n, e) < 0.01
    # and it is the estimate's NED position about the origin
    assert ne_of(lon, lat) == pytest.approx((r["north_m"], r["east_m"]), abs=1e-6)


def test_geojson_geometry_is_the_mission_in_ned(written: Any) -> None:
    res, cfg, _report, out = written
    fc = json.loads((out / "mission.geojson").read_text(encoding="utf-8"))
    (track,) = by_kind(fc, "track")
    assert track["geometry"]["type"] == "LineString"
    ne = np.array([ne_of(*p) for p in track["geometry"]["coordinates"]])
    np.testing.assert_allclose(ne, np.array([(n, e) for _t, n, e in res.path]), atol=1e-6)
    (area,) = by_kind(fc, "search_area")
    ring = np.array([ne_of(*p) for p in area["geometry"]["coordinates"][0]])
    a = cfg.area
    np.testing.assert_allclose(ring.min(axis=0), [a.north_min_m, a.east_min_m], atol=1e-6)
    np.testing.assert_allclose(ring.max(axis=0), [a.north_max_m, a.east_max_m], atol=1e-6)
    for f, ob in zip(by_kind(fc, "obstacle"), a.obstacles, strict=True):
        pts = np.array([ne_of(*p) for p in f["geometry"]["coordinates"][0]])
        radii = np.hypot(pts[:, 0] - ob.north_m, pts[:, 1] - ob.east_m)
        np.testing.assert_allclose(radii, ob.radius_m, atol=1e-6)
    # the ellipse is the covariance's 1-sigma contour: Mahalanobis distance 1 at every vertex
    (ell,) = by_kind(fc, "sigma_ellipse")
    est = res.estimate
    pts = np.array([ne_of(*p) for p in ell["geometry"]["coordinates"][0]]) - est.position_ne
    maha = np.einsum("ij,jk,ik->i", pts, np.linalg.inv(est.cov), pts)
    np.testing.assert_allclose(maha, 1.0, atol=1e-5)


def test_polygon_rings_are_closed_and_counter_clockwise(written: Any) -> None:
    _res, _cfg, _report, out = written
    fc = json.loads((out / "mission.geojson").read_text(encoding="utf-8"))
    for f in fc["features"]:
        if f["geometry"]["type"] != "Polygon":
            continue
        ring = np.array(f["geometry"]["coordinates"][0])
        assert np.array_equal(ring[0], ring[-1]) and len(ring) >= 4
        x, y = ring[:, 0], ring[:, 1]
        assert np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]) > 0, f["properties"]["kind"]  # RFC 7946 3.1.6


def test_kml_parses_in_the_kml_22_namespace_and_matches_the_geojson(written: Any) -> None:
    _res, _cfg, report, out = written
    root = ET.parse(out / "mission.kml").getroot()
    assert root.tag == f"{K}kml"
    marks = root.findall(f"{K}Document/{K}Placemark")
    names = [m.findtext(f"{K}name") for m in marks]
    assert names == ["search area", "obstacle 0", "obstacle 1", "vehicle track", "beacon 0 estimate",
                     "beacon 0 1-sigma ellipse"]
    point = root.find(f".//{K}Placemark/{K}Point/{K}coordinates")
    assert point is not None and point.text is not None
    lon, lat, _alt = (float(v) for v in point.text.split(","))
    r = report["estimate"]
    n, e, _d = pymap3d.geodetic2ned(lat, lon, ORIGIN[2], r["lat"], r["lon"], ORIGIN[2])
    assert math.hypot(n, e) < 0.01
    track = root.find(f".//{K}LineString/{K}coordinates")
    assert track is not None and track.text is not None
    assert len(track.text.split()) == 101
    for ring in root.iter(f"{K}LinearRing"):
        coords = ring.findtext(f"{K}coordinates")
        assert coords is not None
        c = coords.split()
        assert c[0] == c[-1] and len(c) >= 4
    styles = {s.get("id") for s in root.iter(f"{K}Style")}
    assert {m.findtext(f"{K}styleUrl").lstrip("#") for m in marks} <= styles  # type: ignore[union-attr]
    data = {d.get("name"): d.findtext(f"{K}value") for d in marks[4].iter(f"{K}Data")}
    assert float(data["sigma_m"]) == pytest.approx(report["estimate"]["sigma_m"])  # type: ignore[arg-type]


def test_no_origin_no_files(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    res = make_result(origin=None)
    assert write_exports(res, make_cfg(), tmp_path) == []
    assert not (tmp_path / "mission.geojson").exists() and not (tmp_path / "mission.kml").exists()
    assert "no geodetic origin" in caplog.text


def test_no_estimate_and_no_path_still_give_valid_files() -> None:
    res = make_result()
    res.estimate = None
    res.path = [(0.0, 0.0, 0.0)]
    feats = features(res, config_from_dict({}))
    assert [f.kind for f in feats] == ["search_area"]
    fc = geojson.loads(json.dumps(to_geojson(feats, ORIGIN)))
    assert fc.is_valid, fc.errors()
    ET.fromstring(to_kml(feats).split("?>", 1)[1])
