"""ROS 2 optimiser node: runs the DOE + response-surface optimisation as a service.

Interface (node name ``optimizer`` by default):

* service ``~/run_doe`` (``std_srvs/srv/Trigger``): runs the study with the
  current parameters and answers when it is done with ``success`` and a
  summary (or ``success=False`` and the reason, e.g. a run already in
  progress). The service callback is in a reentrant callback group on a
  :class:`MultiThreadedExecutor`: the run blocks only its own executor
  thread, so parameter services and other callbacks keep answering, and a
  second call during a run is answered at once with ``success=False``.
* service ``~/cancel`` (``std_srvs/srv/Trigger``): stops a running ``~/run_doe`` within a
  chunk of simulations (that call then answers ``success=False``, "cancelled ...").
* ``~/progress`` (``std_msgs/String``, reliable): one line per stage update, with the
  percentage done.
* DOE requests over the run limit (``HALFCAR_MAX_RUNS``, e.g. ``levels=60`` on 4 factors:
  12.96 M runs) are refused when the parameter is set, with the count in the reason.
* ``~/recommended`` (``diagnostic_msgs/DiagnosticStatus``, reliable,
  transient-local depth 1 = latched): ``values`` holds one ``KeyValue`` per
  recommended coefficient (SI, ``repr`` of the float) plus the composite
  desirability ``D`` and the % change of every goal response (simulated).
* ``~/recommended_array`` (``std_msgs/Float64MultiArray``, latched): the
  coefficients in the order of ``layout.dim[0].label`` (comma-separated names).
* parameters ``recommended.<name>`` (double, NaN until a run) are set to the
  recommended coefficients; they cannot be set from outside.

DOE settings are the parameters of :data:`halfcar.doe.settings.DEFAULTS`
(``factors``, ``range_pct``, ``design``, ``levels``, ``centre_points``,
``ccd_kind``, ``speeds_kmh``, ``road``, ``model``, ``goals``, ``aggregate``,
``rate``, ``direct``, ``vehicle_yaml``), validated as a whole on every change.

Parameter ``scheduler`` (string, default empty): the address of a Dask scheduler
(``tcp://host:8786``, docs/scale.md) the DOE's simulations are submitted to, with the same
numbers as in this process; empty: they run in this process.
"""

from __future__ import annotations

import math
import sys
import threading

import rclpy
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.exceptions import InvalidParameterTypeException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _impl
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String
from std_srvs.srv import Trigger

from halfcar.common.executor import make_executor
from halfcar.doe.settings import DEFAULTS, config_from_settings
from halfcar.doe.study import Cancelled, RunControl, run_study
from halfcar.vehicle.params import PARAM_NAMES

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)

_DESCRIPTIONS = {
    "factors": "vehicle parameters varied by the DOE",
    "range_pct": "+- range around the base vehicle (%)",
    "design": "full | ccd | bbd",
    "levels": "levels of the full factorial",
    "centre_points": "extra centre points",
    "ccd_kind": "face | rotatable | inscribed | circumscribed",
    "speeds_kmh": "scenario speeds (km/h); several make a robust study",
    "road": "bump | step | sine | iso8608",
    "model": "linear | interaction | quadratic",
    "goals": "response:goal[:lower:target:upper[:weight[:importance]]]",
    "aggregate": "mean | worst desirability over scenarios",
    "rate": "simulation rate (Hz)",
    "direct": "also optimise directly on the simulator",
    "vehicle_yaml": "calibrated base vehicle YAML (empty: Table 3)",
}


_NUMERIC = {"range_pct", "rate", "speeds_kmh"}
_NUMERIC_TYPES = {Parameter.Type.INTEGER, Parameter.Type.DOUBLE, Parameter.Type.INTEGER_ARRAY,
                  Parameter.Type.DOUBLE_ARRAY}


#: The node's own parameters beyond the DOE settings (:data:`halfcar.doe.settings.DEFAULTS`).
NODE_DEFAULTS = {"scheduler": ""}


class OptimizerNode(Node):
    """Thin adapter around :func:`halfcar.doe.study.run_study`."""

    def __init__(self, **kwargs):
        super().__init__("optimizer", **kwargs)
        for name, default in DEFAULTS.items():
            # Numbers accept integers too (``-p range_pct:=25``); the settings check the rest.
            self.declare_parameter(name, default, ParameterDescriptor(
                description=_DESCRIPTIONS[name], dynamic_typing=name in _NUMERIC))
        self.declare_parameter("scheduler", NODE_DEFAULTS["scheduler"], ParameterDescriptor(
            description="Dask scheduler address for the DOE's simulations (empty: in this "
                        "process)"))
        for name in PARAM_NAMES:
            self.declare_parameter(f"recommended.{name}", math.nan, ParameterDescriptor(
                description=f"recommended {name} from the last run (output, SI)"))
        self._internal_set = False
        self._busy = threading.Lock()
        self._validate(self._settings())  # fail at start-up on bad launch parameters
        self.add_on_set_parameters_callback(self._on_set)
        self._progress = self.create_publisher(String, "~/progress", RELIABLE)
        self._rec = self.create_publisher(DiagnosticStatus, "~/recommended", LATCHED)
        self._rec_arr = self.create_publisher(Float64MultiArray, "~/recommended_array", LATCHED)
        group = ReentrantCallbackGroup()
        self._srv = self.create_service(Trigger, "~/run_doe", self._run_doe,
                                        callback_group=group)
        self._cancel_srv = self.create_service(Trigger, "~/cancel", self._cancel,
                                               callback_group=group)
        self._control: RunControl | None = None
        self.last_result = None
        self.get_logger().info("ready: call ~/run_doe (std_srvs/Trigger) to run the DOE")

    # -- parameters ---------------------------------------------------------------------
    def _settings(self, changes=None) -> dict:
        s = {n: self.get_parameter(n).value for n in DEFAULTS}
        s.update(changes or {})
        return s

    def _validate(self, settings):
        return config_from_settings(settings)

    def _on_set(self, params):
        changes = {}
        for p in params:
            if p.name.startswith("recommended."):
                if not self._internal_set:
                    return SetParametersResult(successful=False, reason=(
                        f"{p.name} is an output of ~/run_doe and cannot be set"))
                continue
            if p.name in DEFAULTS:
                want = Parameter.Type.from_parameter_value(DEFAULTS[p.name])
                ok = p.type_ in _NUMERIC_TYPES if p.name in _NUMERIC else p.type_ == want
                if not ok:
                    return SetParametersResult(successful=False, reason=(
                        f"{p.name} must be of type {want.name}; got {p.type_.name} {p.value!r}"))
                changes[p.name] = p.value
        if changes:
            try:
                self._validate(self._settings(changes))
            except (ValueError, FileNotFoundError) as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    # -- the service --------------------------------------------------------------------
    def _say(self, text: str):
        self._progress.publish(String(data=text))

    def _run_doe(self, request, response):
        if not self._busy.acquire(blocking=False):
            response.success = False
            response.message = "a DOE run is already in progress"
            return response
        try:
            cfg = self._validate(self._settings())
            self._say(f"starting: {len(cfg.scenarios)} scenario(s), {cfg.design} design")
            last = {}

            def report(stage, done, total):
                if last.get(stage) != done:
                    last[stage] = done
                    self._say(f"{stage}: {done}/{total} ({100 * done / max(total, 1):.0f} %)")

            self._control = RunControl(report)
            scheduler = str(self.get_parameter("scheduler").value or "").strip()
            with make_executor(scheduler or None) as executor:
                if scheduler:
                    self._say(f"simulating on {executor.describe()}")
                res = run_study(cfg, self._control, executor)
            self.last_result = res
            self._publish(res)
            response.success = True
            response.message = res.summary()
            self._say("done")
        except Cancelled as exc:
            self.get_logger().info(f"DOE {exc}")
            response.success = False
            response.message = f"DOE {exc}"
            self._say(f"{exc}")
        except Exception as exc:  # report every failure to the caller, keep the node up
            self.get_logger().error(f"DOE failed: {exc}")
            response.success = False
            response.message = f"DOE failed: {exc}"
            self._say(f"failed: {exc}")
        finally:
            self._control = None
            self._busy.release()
        return response

    def _cancel(self, request, response):
        control = self._control
        if control is None:
            response.success, response.message = False, "no DOE run in progress"
            return response
        control.cancel()
        stage = control.state
        response.success = True
        response.message = ("cancelling" + (f" ({stage[0]} at {stage[1]}/{stage[2]})"
                                            if stage else ""))
        return response

    def _publish(self, res):
        rec = res.recommended
        conf = res.confirmation[0]
        status = DiagnosticStatus(level=DiagnosticStatus.OK, name="halfcar_optimizer/recommended",
                                  message=res.summary().splitlines()[0],
                                  hardware_id="halfcar")
        status.values = [KeyValue(key=k, value=repr(v)) for k, v in rec.items()]
        status.values.append(KeyValue(key="D", value=repr(float(res.surrogate.D))))
        for g in res.config.goals:
            col = [c for c in conf.columns if c.startswith(g.response + " (")][0]
            status.values.append(KeyValue(key=f"change_pct.{g.response}",
                                          value=repr(float(conf.loc["% change (simulated)",
                                                                    col]))))
        if res.warnings:
            status.level = DiagnosticStatus.WARN
        arr = Float64MultiArray()
        arr.layout.dim = [MultiArrayDimension(label=",".join(rec), size=len(rec),
                                              stride=len(rec))]
        arr.data = [float(v) for v in rec.values()]
        self._internal_set = True
        try:
            self.set_parameters([Parameter(f"recommended.{k}", Parameter.Type.DOUBLE, float(v))
                                 for k, v in rec.items()])
        finally:
            self._internal_set = False
        self._rec.publish(status)
        self._rec_arr.publish(arr)


def main(args=None):
    """``ros2 run halfcar_optimizer optimizer``: spin the node; exit 2 on bad parameters."""
    from halfcar.common.node_parameters import node_help, wants_help

    if wants_help(sys.argv if args is None else args):  # never starts the node
        print(node_help("optimizer", "halfcar_optimizer",
                        [(k, v, "", _DESCRIPTIONS[k]) for k, v in DEFAULTS.items()],
                        "Services ~/run_doe and ~/cancel (std_srvs/Trigger); progress on "
                        "~/progress (docs/optimizer.md)."))
        return 0
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = OptimizerNode()
        executor = MultiThreadedExecutor(num_threads=3)
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except _impl.RCLError:  # rclpy exposes it from its C extension only
        # Ctrl-C's shutdown can land between two waits: the executor's next wait set then
        # meets a shut-down context. That is the same clean stop, not an error.
        if rclpy.ok():
            raise
    except (ValueError, FileNotFoundError, InvalidParameterTypeException) as exc:
        # Bad launch parameters: a clear message instead of a traceback.
        print(f"optimizer: invalid parameter: {exc}", file=sys.stderr)
        code = 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
