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
                      gravity=None, total=True, extra=None):
    """A Sensor Logger export. ``gravity`` (device frame, Android sign) splits off user accel."""
    gravity = np.tile([0.0, 0.0, G], (len(t_acc), 1)) if gravity is None else gravity
    sign = -1.0 if platform == "ios" else 1.0  # iOS: all axes negated (app's default)
    user = acc - gravity

    def frame(t, v):
        ns = t0_ns + np.rint(np.asarray(t) * 1e9).astype(np.int64)
        return pd.DataFrame({"time": ns, "seconds_elapsed": np.asarray(t) + 0.25,
                             "z": v[:, 2], "y": v[:, 1], "x": v[:, 0]})

    files = {
        "Metadata.csv": pd.DataFrame({"version": [3], "device name": ["test phone"],
                                      "recording time": ["2026-12-13_12-00-00"],
                                      "platform": [platform]}),
        "Accelerometer.csv": frame(t_acc, sign * user),
        "Gravity.csv": frame(t_acc, sign * gravity),
        "Gyroscope.csv": frame(t_gyr, gyr),
        "Orientation.csv": pd.DataFrame({"time": [t0_ns], "seconds_elapsed": [0.0],
                                         "qz": [0.0], "qy": [0.0], "qx": [0.0], "qw": [1.0],
                                         "roll": [0.0], "pitch": [0.0], "yaw": [0.0]}),
    }
    if total and platform == "android":
        files["TotalAcceleration.csv"] = frame(t_acc, acc)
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
