"""The mission on a map: ``mission.geojson`` (RFC 7946) and ``mission.kml`` (KML 2.2), beside report.json.

Both hold the same features in WGS-84 longitude/latitude, converted from local NED with
``pymap3d.ned2geodetic`` about the mission's geodetic origin (the autopilot's GPS_GLOBAL_ORIGIN
or HOME_POSITION, as report.json's ``origin_lla``), the conversion :meth:`Mission.latlon` makes
for report.json's estimate, so the two agree to the last digit:

- the search area as a Polygon, each obstacle as a Polygon (a circle of ``CIRCLE_POINTS``);
- the vehicle's track as a LineString (the mission's 2 Hz path);
- each beacon's estimate as a Point, and its 1-σ ellipse (from the estimate's covariance) as a
  Polygon.

Positions are taken at the origin's height (the plane the estimate lives in): horizontal
positions are what a map needs, and a height of tens of metres moves them by less than a
micrometre. Rings run counter-clockwise with east to the right (RFC 7946 §3.1.6) and are
closed. Without a geodetic origin (no GPS) there is nothing to place on a map: the files are not
written and a warning says why.
"""

from __future__ import annotations

import json
import logging
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d

from companion.app.result import MissionResult
from companion.app.snapshot import sigma_ellipse_ne
from companion.config import Config
from companion.estimation import Estimate

__all__ = ["KML_NS", "GeoFeature", "features", "to_geojson", "to_kml", "write_exports"]

log = logging.getLogger(__name__)

KML_NS = "http://www.opengis.net/kml/2.2"
CIRCLE_POINTS = 64
ELLIPSE_POINTS = 72


@dataclass(frozen=True, slots=True)
class GeoFeature:
    """One feature in WGS-84: ``kind`` (search_area, obstacle, track, estimate, sigma_ellipse),
    a geometry type (Point, LineString, Polygon) and its positions as (lon, lat) pairs (a
    Polygon's one closed exterior ring)."""

    kind: str
    name: str
    geometry: str
    lonlat: list[tuple[float, float]]
    properties: dict[str, Any] = field(default_factory=dict)


def _to_lonlat(ne: np.ndarray, origin: tuple[float, float, float]) -> list[tuple[float, float]]:
    """(north, east) rows -> (lon, lat) pairs, about ``origin`` (lat, lon, h) at its height."""
    pts = np.asarray(ne, dtype=float).reshape(-1, 2)
    lat, lon, _h = pymap3d.ned2geodetic(pts[:, 0], pts[:, 1], np.zeros(len(pts)), *origin)
    return [(float(x), float(y)) for x, y in zip(np.atleast_1d(lon), np.atleast_1d(lat), strict=True)]


def _circle_ne(north_m: float, east_m: float, radius_m: float, n: int = CIRCLE_POINTS) -> np.ndarray:
    """A closed ring, counter-clockwise with east to the right (angle from east towards north)."""
    a = np.linspace(0.0, 2.0 * math.pi, n + 1)
    ring = np.column_stack([north_m + radius_m * np.sin(a), east_m + radius_m * np.cos(a)])
    ring[-1] = ring[0]
    return ring


def _closed(lonlat: list[tuple[float, float]]) -> list[tuple[float, float]]:
    return lonlat if lonlat[0] == lonlat[-1] else [*lonlat, lonlat[0]]


def features(res: MissionResult, cfg: Config) -> list[GeoFeature]:
    """The mission's features in WGS-84; empty without a geodetic origin."""
    origin = res.origin_lla
    if origin is None:
        return []
    o = (float(origin[0]), float(origin[1]), float(origin[2]))
    a = cfg.area
    out: list[GeoFeature] = []
    box = np.array([[a.north_min_m, a.east_min_m], [a.north_min_m, a.east_max_m],
                    [a.north_max_m, a.east_max_m], [a.north_max_m, a.east_min_m],
                    [a.north_min_m, a.east_min_m]])
    out.append(GeoFeature("search_area", "search area", "Polygon", _closed(_to_lonlat(box, o)),
                          {"north_min_m": a.north_min_m, "north_max_m": a.north_max_m,
                           "east_min_m": a.east_min_m, "east_max_m": a.east_max_m}))
    for i, ob in enumerate(a.obstacles):
        ring = _to_lonlat(_circle_ne(ob.north_m, ob.east_m, ob.radius_m), o)
        out.append(GeoFeature("obstacle", f"obstacle {i}", "Polygon", _closed(ring),
                              {"north_m": ob.north_m, "east_m": ob.east_m, "radius_m": ob.radius_m,
                               "safe_distance_m": a.safe_distance_m}))
    if len(res.path) >= 2:
        track = np.array([(n, e) for _t, n, e in res.path])
        out.append(GeoFeature("track", "vehicle track", "LineString", _to_lonlat(track, o),
                              {"points": len(res.path), "start_s": res.path[0][0], "end_s": res.path[-1][0]}))
    fixes = res.beacon_fixes if len(res.beacon_fixes) > 1 else [(0, res.estimate, res.localized)]
    for beacon, est, localized in fixes:
        if est is not None:
            out.extend(_estimate_features(beacon, est, localized, o))
    return out


def _estimate_features(beacon: int, est: Estimate, localized: bool,
                       o: tuple[float, float, float]) -> list[GeoFeature]:
    """One beacon's estimate as a Point and its 1-sigma ellipse as a Polygon."""
    out = []
    props = {"beacon": beacon, "north_m": est.north_m, "east_m": est.east_m, "sigma_m": est.sigma_m,
             "cov_m2": [[float(v) if math.isfinite(v) else None for v in row]
                        for row in np.asarray(est.cov)],
             "n_measurements": est.n_measurements, "ambiguous": est.ambiguous,
             "localized": localized}
    (pt,) = _to_lonlat(np.array([[est.north_m, est.east_m]]), o)
    out.append(GeoFeature("estimate", f"beacon {beacon} estimate", "Point", [pt], props))
    cov = np.asarray(est.cov, dtype=float)
    if np.all(np.isfinite(cov)):
        ring = _to_lonlat(sigma_ellipse_ne(est.north_m, est.east_m, cov, ELLIPSE_POINTS), o)
        out.append(GeoFeature("sigma_ellipse", f"beacon {beacon} 1-sigma ellipse", "Polygon",
                              _closed(ring), {"beacon": beacon, "sigma_m": est.sigma_m}))
    return out


# ---------------------------------------------------------------------------------- GeoJSON


def to_geojson(feats: list[GeoFeature], origin_lla: tuple[float, float, float] | None) -> dict[str, Any]:
    """A FeatureCollection (RFC 7946: positions are [longitude, latitude])."""
    out = []
    for f in feats:
        coords: Any
        if f.geometry == "Point":
            coords = list(f.lonlat[0])
        elif f.geometry == "LineString":
            coords = [list(p) for p in f.lonlat]
        else:
            coords = [[list(p) for p in f.lonlat]]
        out.append({"type": "Feature", "geometry": {"type": f.geometry, "coordinates": coords},
                    "properties": {"kind": f.kind, "name": f.name, **f.properties}})
    return {"type": "FeatureCollection", "features": out,
            "origin_lla": None if origin_lla is None else list(origin_lla)}


# ---------------------------------------------------------------------------------- KML

_STYLES = {  # KML colours are aabbggrr
    "search_area": ("ff575049", None, 2.0),
    "obstacle": ("ff575049", "59575049", 1.5),
    "track": ("ffd16f1f", None, 3.0),
    "sigma_ellipse": ("ff0f48d9", "2e0f48d9", 2.0),
    "estimate": ("ff0f48d9", None, 1.0),
}


def _k(tag: str) -> str:
    return f"{{{KML_NS}}}{tag}"


def _coords(lonlat: list[tuple[float, float]]) -> str:
    return " ".join(f"{lon!r},{lat!r},0" for lon, lat in lonlat)


def to_kml(feats: list[GeoFeature], name: str = "Beacon search mission") -> str:
    """A KML 2.2 document: one Placemark per feature, styled by kind, properties as ExtendedData."""
    ET.register_namespace("", KML_NS)
    root = ET.Element(_k("kml"))
    doc = ET.SubElement(root, _k("Document"))
    ET.SubElement(doc, _k("name")).text = name
    for kind, (line, fill, width) in _STYLES.items():
        st = ET.SubElement(doc, _k("Style"), id=kind)
        ls = ET.SubElement(st, _k("LineStyle"))
        ET.SubElement(ls, _k("color")).text = line
        ET.SubElement(ls, _k("width")).text = f"{width:g}"
        ps = ET.SubElement(st, _k("PolyStyle"))
        ET.SubElement(ps, _k("color")).text = fill or "00ffffff"
        ET.SubElement(ps, _k("fill")).text = "1" if fill else "0"
    for f in feats:
        pm = ET.SubElement(doc, _k("Placemark"))
        ET.SubElement(pm, _k("name")).text = f.name
        ET.SubElement(pm, _k("styleUrl")).text = f"#{f.kind}"
        ext = ET.SubElement(pm, _k("ExtendedData"))
        for key, value in {"kind": f.kind, **f.properties}.items():
            d = ET.SubElement(ext, _k("Data"), name=key)
            ET.SubElement(d, _k("value")).text = json.dumps(value) if not isinstance(value, str) else value
        if f.geometry == "Point":
            g = ET.SubElement(pm, _k("Point"))
            ET.SubElement(g, _k("coordinates")).text = _coords(f.lonlat)
        elif f.geometry == "LineString":
            g = ET.SubElement(pm, _k("LineString"))
            ET.SubElement(g, _k("tessellate")).text = "1"
            ET.SubElement(g, _k("coordinates")).text = _coords(f.lonlat)
        else:
            g = ET.SubElement(pm, _k("Polygon"))
            ET.SubElement(g, _k("tessellate")).text = "1"
            ring = ET.SubElement(ET.SubElement(g, _k("outerBoundaryIs")), _k("LinearRing"))
            ET.SubElement(ring, _k("coordinates")).text = _coords(f.lonlat)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode", xml_declaration=True) + "\n"


def write_exports(res: MissionResult, cfg: Config, out_dir: Path) -> list[Path]:
    """Write ``mission.geojson`` and ``mission.kml`` in ``out_dir``; the paths written (none
    without a geodetic origin)."""
    if res.origin_lla is None:
        log.warning("no geodetic origin (no GPS_GLOBAL_ORIGIN or HOME_POSITION from the autopilot): "
                    "mission.geojson and mission.kml not written")
        return []
    feats = features(res, cfg)
    out_dir.mkdir(parents=True, exist_ok=True)
    gj, kml = out_dir / "mission.geojson", out_dir / "mission.kml"
    gj.write_text(json.dumps(to_geojson(feats, res.origin_lla), indent=1, allow_nan=False) + "\n",
                  encoding="utf-8")
    kml.write_text(to_kml(feats), encoding="utf-8")
    return [gj, kml]
