"""The sun's direction from time and place (NREL SPA through pvlib) and from a photo's EXIF.

:func:`sun_direction` turns a UTC time, a latitude/longitude and the world's ``north`` and ``up``
vectors into the docs/formats.md sun ``direction`` (world space, from the scene toward the sun) with
``pvlib.solarposition.get_solarposition(..., method='nrel_numpy')`` (Reda & Andreas' Solar
Position Algorithm, about 0.0003 degrees). The apparent (refraction-corrected) elevation is used:
it is where the camera saw the sun. Azimuth is clockwise from north, so with ``east = north x
up`` the direction is ``cos(el) (cos(az) north + sin(az) east) + sin(el) up``.

:func:`exif_capture` reads ``DateTimeOriginal`` (with ``OffsetTimeOriginal``, or the GPS UTC
date/time stamp) and the GPS latitude/longitude of a JPEG/TIFF.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
import os

import numpy as np

from ..errors import SceneError

__all__ = ["Capture", "sun_direction", "sun_direction_of", "solar_position", "parse_time", "exif_capture"]


@dataclasses.dataclass(eq=False)
class Capture:
    """When and where the photo was taken: ``time`` a timezone-aware datetime (or None: from
    EXIF), ``latitude``/``longitude`` degrees (north/east positive; None: from EXIF), ``north`` and
    ``up`` world vectors (``north`` is made orthogonal to ``up``), ``altitude`` metres, and
    ``sun_std_deg``: 0 fixes the sun at the computed direction (the fit estimates intensities
    only), > 0 makes it a Gaussian prior of that 1-sigma width."""

    time: _dt.datetime | None = None
    latitude: float | None = None
    longitude: float | None = None
    north: np.ndarray = dataclasses.field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    up: np.ndarray = dataclasses.field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    altitude: float = 0.0
    sun_std_deg: float = 0.0

    @property
    def complete(self) -> bool:
        return self.time is not None and self.latitude is not None and self.longitude is not None


def parse_time(text: str, key: str = "capture.time", path=None) -> _dt.datetime:
    """An ISO 8601 time with a zone (``2024-06-21T12:00:00Z``, ``...+02:00``) as an aware datetime;
    a time without a zone is an error (a photo's local time is not UTC)."""
    s = str(text).strip()
    try:
        t = _dt.datetime.fromisoformat(s[:-1] + "+00:00" if s.endswith(("Z", "z")) else s)
    except ValueError:
        raise SceneError(f"expected an ISO 8601 time such as 2024-06-21T12:00:00Z, got {s!r}", path=path,
                         key=key) from None
    if t.tzinfo is None:
        raise SceneError(f"the time {s!r} has no time zone: write it in UTC with a trailing Z "
                         "(e.g. 2024-06-21T12:00:00Z) or with an offset (+02:00)", path=path, key=key)
    return t


def solar_position(time: _dt.datetime, latitude: float, longitude: float, altitude: float = 0.0,
                   pressure: float | None = None, temperature: float = 12.0, delta_t: float | None = 67.0):
    """``(apparent_elevation_deg, azimuth_deg)`` from pvlib's NREL SPA (``'nrel_numpy'``);
    ``pressure`` Pa (default: from ``altitude``), ``temperature`` deg C, ``delta_t`` TT - UT
    seconds (pvlib's default 67 s; None lets pvlib compute it)."""
    import pandas as pd
    import pvlib

    ts = pd.DatetimeIndex([pd.Timestamp(time).tz_convert("UTC")])
    kw = {} if delta_t is None else {"delta_t": delta_t}
    sp = pvlib.solarposition.get_solarposition(ts, float(latitude), float(longitude), altitude=float(altitude),
                                               pressure=pressure, method="nrel_numpy", temperature=temperature,
                                               **kw)
    return float(sp["apparent_elevation"].iloc[0]), float(sp["azimuth"].iloc[0])


def sun_direction(elevation_deg: float, azimuth_deg: float, north=(0.0, 1.0, 0.0), up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """World direction ``(3,) float64`` toward the sun at ``elevation``/``azimuth`` (degrees,
    azimuth clockwise from north seen from above) for a world with those ``north`` and ``up``."""
    u = np.asarray(up, np.float64)
    u = u / np.linalg.norm(u)
    n = np.asarray(north, np.float64)
    n = n - (n @ u) * u
    if np.linalg.norm(n) < 1e-9:
        raise ValueError("north must not be parallel to up")
    n = n / np.linalg.norm(n)
    e = np.cross(n, u)
    el, az = math.radians(elevation_deg), math.radians(azimuth_deg)
    return math.cos(el) * (math.cos(az) * n + math.sin(az) * e) + math.sin(el) * u


def sun_direction_of(cap: Capture, path=None) -> tuple[np.ndarray, dict]:
    """The sun direction of a complete :class:`Capture` and a dict of what it came from; a sun
    below the horizon is bad input (the photo would have no direct sun)."""
    if not cap.complete:
        missing = [k for k in ("time", "latitude", "longitude") if getattr(cap, k) is None]
        raise SceneError(f"the capture has no {', '.join(missing)} (neither in scene.yaml, on the command line "
                         "nor in the photo's EXIF)", path=path, key="capture")
    el, az = solar_position(cap.time, cap.latitude, cap.longitude, cap.altitude)
    if el <= 0:
        raise SceneError(f"the sun is below the horizon at {cap.time.isoformat()} (elevation {el:.2f} degrees) at "
                         f"latitude {cap.latitude}, longitude {cap.longitude}", path=path, key="capture.time")
    d = sun_direction(el, az, cap.north, cap.up)
    return d, {"elevation_deg": el, "azimuth_deg": az, "time_utc": cap.time.astimezone(_dt.timezone.utc).isoformat(),
               "latitude": cap.latitude, "longitude": cap.longitude, "method": "pvlib nrel_numpy (NREL SPA)"}


def _rational(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        num, den = v
        return float(num) / float(den)


def _dms(v) -> float:
    d, m, s = (_rational(x) for x in v)
    return d + m / 60.0 + s / 3600.0


def exif_capture(path) -> dict:
    """What the photo's EXIF says about when and where: ``{"time": aware datetime or None,
    "latitude": float or None, "longitude": float or None, "time_from": str}``. The time is
    ``DateTimeOriginal`` with ``OffsetTimeOriginal``; without the offset, the GPS UTC date and
    time stamps; a local time with neither is not used (its zone is unknown)."""
    out = {"time": None, "latitude": None, "longitude": None, "time_from": None}
    path = os.fspath(path)
    try:
        from PIL import Image

        with Image.open(path) as im:
            ex = im.getexif()
            exif = ex.get_ifd(0x8769)
            gps = ex.get_ifd(0x8825)
    except Exception:  # not an image PIL reads (EXR, HDR): no EXIF
        return out
    if gps:
        try:
            lat, lon = _dms(gps[2]), _dms(gps[4])
            out["latitude"] = -lat if str(gps.get(1, "N")).upper().startswith("S") else lat
            out["longitude"] = -lon if str(gps.get(3, "E")).upper().startswith("W") else lon
        except (KeyError, TypeError, ValueError, ZeroDivisionError):
            pass
    dto = exif.get(0x9003) if exif else None  # DateTimeOriginal
    off = exif.get(0x9011) if exif else None  # OffsetTimeOriginal
    if dto:
        try:
            local = _dt.datetime.strptime(str(dto).strip(), "%Y:%m:%d %H:%M:%S")
            if off:
                out["time"] = _dt.datetime.fromisoformat(local.isoformat() + str(off).strip())
                out["time_from"] = "DateTimeOriginal + OffsetTimeOriginal"
        except ValueError:
            pass
    if out["time"] is None and gps and 29 in gps and 7 in gps:  # GPSDateStamp, GPSTimeStamp (UTC)
        try:
            d = _dt.datetime.strptime(str(gps[29]).strip(), "%Y:%m:%d")
            h, m, s = (_rational(x) for x in gps[7])
            out["time"] = (d + _dt.timedelta(hours=h, minutes=m, seconds=s)).replace(tzinfo=_dt.timezone.utc)
            out["time_from"] = "GPSDateStamp + GPSTimeStamp (UTC)"
        except (TypeError, ValueError, ZeroDivisionError):
            pass
    return out


def complete_from_exif(cap: Capture, image_path) -> tuple[Capture, dict]:
    """``cap`` with its missing time/latitude/longitude filled from the photo's EXIF."""
    if cap.complete or image_path is None:
        return cap, {}
    ex = exif_capture(image_path)
    filled = {}
    for k in ("time", "latitude", "longitude"):
        if getattr(cap, k) is None and ex[k] is not None:
            filled[k] = ex[k]
    if filled:
        cap = dataclasses.replace(cap, **filled)
    return cap, {"from_exif": sorted(filled), **({"exif_time_from": ex["time_from"]} if "time" in filled else {})}
