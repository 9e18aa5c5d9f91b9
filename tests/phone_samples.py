"""Small sample exports in each phone app's format, written from known device-frame data.

Column names, units and signs follow the apps' own documentation (see
docs/bags.md); the importers must undo them. ``acc``/``gyr`` here are in the
*device* frame, as specific force (+g on z flat on a table) and rad/s.
"""

import io
import zipfile

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation

G = 9.80665


def device_from_vehicle(acc_v, gyr_v, rpy_deg):
    """What a phone with attitude ``rpy_deg`` in the vehicle reads (inverse of the import)."""
    R = Rotation.from_euler("xyz", np.radians(rpy_deg))
    return R.inv().apply(acc_v), R.inv().apply(gyr_v)


def sensor_logger_zip(path, t0_ns, t_acc, acc, t_gyr, gyr, *, platform="android",
                      gravity=None, total=True, extra=None, style="lower", times="both",
                      standardisation=None, location=None):
    """A Sensor Logger export. ``gravity`` (device frame, Android sign) splits off user accel.

    ``style``: the axis columns as the app writes them (``lower``: ``z, y, x``), ``upper``
    (``Z, Y, X``) or ``unit`` (``ACCELEROMETER Z (m/s²)``-style, as re-exported files
    carry); ``times``: ``both`` (``time`` ns + ``seconds_elapsed``), ``ns`` or ``elapsed``;
    ``standardisation``: None (no such Metadata column, older app versions) or a bool:
    the app's "Standardise Units & Frames" (iOS values then already have Android's sign);
    ``location``: dict(t, speed, lat, lon, alt, hacc, vacc) for ``Location.csv``.
    """
    gravity = np.tile([0.0, 0.0, G], (len(t_acc), 1)) if gravity is None else gravity
    # iOS: all axes negated (the app's default, unless standardised)
    sign = -1.0 if platform == "ios" and not standardisation else 1.0
    user = acc - gravity

    def frame(t, v, sensor):
        ns = t0_ns + np.rint(np.asarray(t) * 1e9).astype(np.int64)
        cols = {}
        if times in ("both", "ns"):
            cols["time"] = ns
        if times in ("both", "elapsed"):
            cols["seconds_elapsed"] = np.asarray(t) + 0.25
        unit = "rad/s" if sensor == "GYROSCOPE" else "m/s²"
        for k, a in ((2, "z"), (1, "y"), (0, "x")):
            name = {"lower": a, "upper": a.upper(),
                    "unit": f"{sensor} {a.upper()} ({unit})"}[style]
            cols[name] = v[:, k]
        return pd.DataFrame(cols)

    # Metadata.csv columns as in public Sensor Logger 1.28 / 1.68 exports on GitHub (no
    # licence, not copied: e.g. Santollan/ML-Project---Driving, Frac0103/me2601-a3-imu-data);
    # 'standardisation' (true/false) and 'platform version' appear in the newer one.
    meta = {"version": [3], "device name": ["test phone"],
            "recording epoch time": [t0_ns // 10**6], "recording time": ["2026-12-13_12-00-00"],
            "recording timezone": ["Europe/Berlin"], "platform": [platform],
            "appVersion": ["1.68.1"], "device id": ["0000"],
            "sensors": ["Accelerometer|Gravity|Gyroscope|Orientation|Location"],
            "sampleRateMs": ["10|10|10|10|0"]}
    if standardisation is not None:
        meta["standardisation"] = [str(bool(standardisation)).lower()]
        meta["platform version"] = ["17"]
    files = {
        "Metadata.csv": pd.DataFrame(meta),
        "Accelerometer.csv": frame(t_acc, sign * user, "ACCELEROMETER"),
        "Gravity.csv": frame(t_acc, sign * gravity, "GRAVITY"),
        "Gyroscope.csv": frame(t_gyr, gyr, "GYROSCOPE"),
        "Orientation.csv": pd.DataFrame({"time": [t0_ns], "seconds_elapsed": [0.0],
                                         "qz": [0.0], "qy": [0.0], "qx": [0.0], "qw": [1.0],
                                         "roll": [0.0], "pitch": [0.0], "yaw": [0.0]}),
    }
    if total and platform == "android":
        files["TotalAcceleration.csv"] = frame(t_acc, acc, "TOTALACCELERATION")
    if location is not None:
        lt = np.asarray(location["t"])
        files["Location.csv"] = pd.DataFrame({
            "time": t0_ns + np.rint(lt * 1e9).astype(np.int64), "seconds_elapsed": lt + 0.25,
            "bearingAccuracy": 10.0, "speedAccuracy": 0.5, "verticalAccuracy": location["vacc"],
            "horizontalAccuracy": location["hacc"], "speed": location["speed"], "bearing": 90.0,
            "altitude": location["alt"], "longitude": location["lon"],
            "latitude": location["lat"]})
    files.update(extra or {})
    with zipfile.ZipFile(path, "w") as zf:
        for name, df in files.items():
            zf.writestr(f"2026-12-13_12-00-00/{name}",
                        df if isinstance(df, str) else df.to_csv(index=False))
    return path


def phyphox_csv(path, t, acc=None, gyr=None, *, sep=",", decimal="."):
    """phyphox 'Raw Data.csv' ('Acceleration with g' or 'Gyroscope' experiment)."""
    cols = {"Time (s)": t}
    if acc is not None:
        cols.update({f"Acceleration {a} (m/s^2)": acc[:, k] for k, a in enumerate("xyz")})
        cols["Absolute acceleration (m/s^2)"] = np.linalg.norm(acc, axis=1)
    if gyr is not None:
        cols.update({f"Gyroscope {a} (rad/s)": gyr[:, k] for k, a in enumerate("xyz")})
        cols["Absolute (rad/s)"] = np.linalg.norm(gyr, axis=1)
    buf = io.StringIO()
    pd.DataFrame(cols).to_csv(buf, index=False, sep=sep, decimal=decimal, quoting=1)
    path.write_text(buf.getvalue())
    return path


def matlab_csv(path, timestamps, acc=None, gyr=None, *, style="synchronize"):
    """A CSV as MATLAB's writetimetable writes MATLAB Mobile's timetables."""
    cols = {"Timestamp": timestamps}
    if style == "synchronize":  # writetimetable(synchronize(Acceleration, AngularVelocity))
        if acc is not None:
            cols.update({f"{a}_Acceleration": acc[:, k] for k, a in enumerate("XYZ")})
        if gyr is not None:
            cols.update({f"{a}_AngularVelocity": gyr[:, k] for k, a in enumerate("XYZ")})
    else:  # writetimetable(Acceleration) / writetimetable(AngularVelocity)
        v = acc if acc is not None else gyr
        cols.update({a: v[:, k] for k, a in enumerate("XYZ")})
    pd.DataFrame(cols).to_csv(path, index=False, float_format="%.17g")
    return path


def matlab_datetimes(t, start="2026-12-13 12:00:00"):
    """MATLAB's default datetime display, e.g. '13-Dec-2026 12:00:00.125'."""
    ts = pd.Timestamp(start) + pd.to_timedelta(np.asarray(t), unit="s")
    return [x.strftime("%d-%b-%Y %H:%M:%S.%f")[:-3] for x in ts]


# -- phyphox 1.1.x ----------------------------------------------------------------------------
# Layout as in public phyphox 1.1.13/1.1.16 exports on GitHub (no licence, so not copied into
# the project; e.g. maennenajere/MotionPath, raltm2e/imu_phyphox): one CSV per sensor with
# quoted headers "Time (s)","X (m/s^2)",... (older: Raw Data.csv with "Linear Acceleration x
# (m/s^2)"), numbers like 5.834833311E-3 and NaN, a meta/ folder: time.csv with START/PAUSE
# events ("START",0.000000000000000E0,1.739964421115021E9,"2025-02-19 13:27:01.115
# UTC+02:00") and device.csv (property,value: version, build, fileFormat, deviceModel,
# deviceBrand, deviceRelease, ...); Location.csv's vertical accuracy is labelled (°) by the
# iOS app although it is in metres. The export dialog's other CSV flavours: tab or semicolon
# separated, with decimal point or decimal comma.
def _phyphox_number(v: float) -> str:
    if np.isnan(v):
        return "NaN"
    m, e = f"{v:.9E}".split("E")
    return f"{m}E{int(e)}"


def _phyphox_text(cols, sep, decimal):
    head = sep.join(f'"{c}"' for c in cols)
    rows = np.column_stack(list(cols.values()))
    body = "\n".join(sep.join(_phyphox_number(v).replace(".", decimal) for v in r)
                     for r in rows)
    return head + "\n" + body + "\n"


def phyphox_export(path, t, acc=None, gyr=None, *, linear=None, location=None, sep=",",
                   decimal=".", events=None, device=True, as_zip=True):
    """A phyphox 1.1.x export (zip or folder). ``events``: [(event, experiment t, system t)]."""
    files = {}
    if acc is not None:
        files["Accelerometer.csv"] = {"Time (s)": t, **{f"{a} (m/s^2)": acc[:, k]
                                                        for k, a in enumerate("XYZ")}}
    if linear is not None:
        files["Linear Acceleration.csv"] = {"Time (s)": t, **{f"{a} (m/s^2)": linear[:, k]
                                                              for k, a in enumerate("XYZ")}}
    if gyr is not None:
        files["Gyroscope.csv"] = {"Time (s)": t, **{f"{a} (rad/s)": gyr[:, k]
                                                   for k, a in enumerate("XYZ")}}
    if location is not None:
        files["Location.csv"] = {
            "Time (s)": location["t"], "Latitude (°)": location["lat"],
            "Longitude (°)": location["lon"], "Height (m)": location["alt"],
            "Velocity (m/s)": location["speed"], "Direction (°)": np.full(len(location["t"]), 90.0),
            "Horizontal Accuracy (m)": location["hacc"], "Vertical Accuracy (°)": location["vacc"]}
    text = {name: _phyphox_text(cols, sep, decimal) for name, cols in files.items()}
    events = events if events is not None else [("START", 0.0, 1765627200.5)]
    text["meta/time.csv"] = ('"event","experiment time","system time","system time text"\n'
                             + "".join(f'"{e}",{x:.15E},{s:.15E},"2026-12-13 13:00:00.500 '
                                       f'UTC+01:00"\n' for e, x, s in events))
    if device:
        text["meta/device.csv"] = ('"property","value"\n"version","1.1.16"\n"build","11317"\n'
                                   '"fileFormat","1.18"\n"deviceModel","Pixel 7"\n'
                                   '"deviceBrand","Google"\n"deviceBoard",""\n'
                                   '"deviceBaseOS","Android"\n"deviceRelease","14"\n')
    if as_zip:
        with zipfile.ZipFile(path, "w") as zf:
            for name, body in text.items():
                zf.writestr(name, body)
    else:
        for name, body in text.items():
            (path / name).parent.mkdir(parents=True, exist_ok=True)
            (path / name).write_text(body)
    return path


# -- SensorLog (iOS) --------------------------------------------------------------------------
# Column names and units as SensorLog writes them (seen in public analysis scripts that read
# its CSVs): loggingTime(txt) ISO 8601 with the zone, per-sensor *_sinceReboot(s) stamps,
# Core Motion accelerations in g with the iOS sign (z = -1 flat, screen up), rad/s rates,
# locationSpeed(m/s) = -1 while unknown, the last fix repeated on every row.
SENSORLOG_LOCATION = ["locationTimestamp_since1970(s)", "locationLatitude(WGS84)",
                      "locationLongitude(WGS84)", "locationAltitude(m)", "locationSpeed(m/s)",
                      "locationSpeedAccuracy(m/s)", "locationCourse(°)",
                      "locationVerticalAccuracy(m)", "locationHorizontalAccuracy(m)"]


def sensorlog_csv(path, t, acc, gyr, *, epoch0=1765627200.25, reboot0=62608.0, location=None,
                  log_delay=0.004, sep=",", accel="accelerometer", tz="Europe/Berlin",
                  zone=True):
    """A SensorLog CSV of device-frame ``acc`` (specific force, m/s^2) and ``gyr`` (rad/s).

    ``loggingTime`` is the wall clock in ``tz``, with its offset (``zone``) or, as some app
    versions and re-exports write it, local time without one."""
    n = len(t)
    rng = np.random.default_rng(1)
    wall = epoch0 + t + log_delay + rng.uniform(0, 0.002, n)  # logged a little after sampling
    loc_t = np.full(n, np.nan)
    loc = {c: np.full(n, np.nan) for c in SENSORLOG_LOCATION[1:]}
    if location is not None:
        lt = np.asarray(location["t"])
        k = np.searchsorted(lt, t, side="right") - 1  # the last fix on every row
        has = k >= 0
        loc_t[has] = epoch0 + lt[k[has]]
        for c, key in zip(SENSORLOG_LOCATION[1:6], ("lat", "lon", "alt", "speed", "sacc"),
                          strict=True):
            v = np.asarray(location.get(key, np.full(lt.size, 0.5)), float)
            loc[c][has] = v[k[has]]
        loc["locationVerticalAccuracy(m)"][has] = np.asarray(location["vacc"])[k[has]]
        loc["locationHorizontalAccuracy(m)"][has] = np.asarray(location["hacc"])[k[has]]
    g_ios = -acc / G  # Core Motion: g units, opposite sign
    local = [pd.Timestamp(w, unit="s", tz="UTC").tz_convert(tz) for w in wall]
    cols = {"loggingTime(txt)": [(x if zone else x.tz_localize(None))
                                 .isoformat(timespec="milliseconds") for x in local],
            "loggingSample(N)": np.arange(n),
            # epoch seconds with microseconds, as the app writes them
            SENSORLOG_LOCATION[0]: ["" if np.isnan(v) else f"{v:.6f}" for v in loc_t], **loc}
    if accel == "accelerometer":
        cols["accelerometerTimestamp_sinceReboot(s)"] = reboot0 + t
        cols.update({f"accelerometerAcceleration{a}(G)": g_ios[:, k] for k, a in enumerate("XYZ")})
    cols["motionTimestamp_sinceReboot(s)"] = reboot0 + t
    cols.update({"motionYaw(rad)": 0.1, "motionRoll(rad)": 0.0, "motionPitch(rad)": 0.0})
    cols.update({f"motionRotationRate{a}(rad/s)": gyr[:, k] for k, a in enumerate("XYZ")})
    grav = np.tile([0.0, 0.0, -1.0], (n, 1))
    cols.update({f"motionUserAcceleration{a}(G)": g_ios[:, k] - grav[:, k]
                 for k, a in enumerate("XYZ")})
    cols.update({f"motionGravity{a}(G)": grav[:, k] for k, a in enumerate("XYZ")})
    df = pd.DataFrame(cols)
    df.to_csv(path, index=False, sep=sep, na_rep="", float_format="%.10g")
    return path


# -- AndroSensor ------------------------------------------------------------------------------
# Header cells with the app's own spacing (from public scripts reading its CSVs:
# 'LOCATION Latitude : ', 'LOCATION Speed ( Kmh)', 'Time since start in ms ',
# 'YYYY-MO-DD HH-MI-SS_SSS' holding '2018-04-04 21:39:36:123'); ';'-separated with decimal
# commas in many locales; those scripts skip a line above the header (header=1).
def androsensor_csv(path, t_ms, acc, gyr=None, *, wall0="2026-12-13 12:00:00.000", sep=";",
                    decimal=",", gyro_unit="rad/s", title=True, location=None,
                    encoding="utf-8"):
    """An AndroSensor CSV: ``t_ms`` integer ms since start, device-frame acc/gyr (SI)."""
    n = len(t_ms)
    grav = np.tile([0.0, 0.0, G], (n, 1))
    cols = {f"ACCELEROMETER {a} (m/s²)": acc[:, k] for k, a in enumerate("XYZ")}
    cols.update({f"GRAVITY {a} (m/s²)": grav[:, k] for k, a in enumerate("XYZ")})
    cols.update({f"LINEAR ACCELERATION {a} (m/s²)": acc[:, k] - grav[:, k]
                 for k, a in enumerate("XYZ")})
    if gyr is not None:
        f = 180 / np.pi if gyro_unit == "°/s" else 1.0
        cols.update({f"GYROSCOPE {a} ({gyro_unit})": gyr[:, k] * f for k, a in enumerate("XYZ")})
    lat = lon = alt = spd = acc_m = np.zeros(n)
    if location is not None:
        k = np.searchsorted(np.asarray(location["t"]) * 1000, t_ms, side="right") - 1
        has = k >= 0
        pick = {key: np.where(has, np.asarray(location[key])[np.maximum(k, 0)], 0.0)
                for key in ("lat", "lon", "alt", "speed", "hacc")}
        lat, lon, alt, acc_m = pick["lat"], pick["lon"], pick["alt"], pick["hacc"]
        spd = pick["speed"] * 3.6
    cols.update({"LOCATION Latitude : ": lat, "LOCATION Longitude : ": lon,
                 "LOCATION Altitude ( m)": alt, "LOCATION Altitude-google ( m)": alt,
                 "LOCATION Speed ( Kmh)": spd, "LOCATION Accuracy ( m)": acc_m,
                 "LOCATION ORIENTATION (°)": np.zeros(n), "Satellites in range": np.zeros(n),
                 "Time since start in ms ": np.asarray(t_ms, np.int64)})
    wall = pd.Timestamp(wall0) + pd.to_timedelta(np.asarray(t_ms), unit="ms")
    cols["YYYY-MO-DD HH-MI-SS_SSS"] = [w.strftime("%Y-%m-%d %H:%M:%S:%f")[:-3] for w in wall]
    buf = io.StringIO()
    pd.DataFrame(cols).to_csv(buf, index=False, sep=sep, decimal=decimal, float_format="%.8f")
    text = ("AndroSensor recording\n" if title else "") + buf.getvalue()
    path.write_bytes(text.encode(encoding))
    return path


def gps_track(duration, rate=1.0, v0=10.0, accel=0.5, lat0=50.7766, lon0=6.0834):
    """A straight eastward drive: fixes at ``rate`` Hz, speed v0 + accel * t (m/s)."""
    t = np.arange(0.0, duration, 1.0 / rate)
    v = v0 + accel * t
    x = v0 * t + 0.5 * accel * t ** 2
    return {"t": t, "speed": v, "lat": np.full(t.size, lat0),
            "lon": lon0 + np.degrees(x / (6371e3 * np.cos(np.radians(lat0)))),
            "alt": 180.0 + 0.0 * t, "hacc": np.full(t.size, 4.0), "vacc": np.full(t.size, 6.0)}
