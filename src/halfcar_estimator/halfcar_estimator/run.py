"""Shared entry-point logic of this package's nodes: start, refuse bad parameters, spin, stop."""

from __future__ import annotations

import sys
from collections.abc import Callable

import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _impl


def _executor(kind: str):
    """``events``: rclpy's EventsExecutor (Jazzy, experimental): a fraction of the
    SingleThreadedExecutor's per-callback cost, but in this rclpy it does not return on
    Ctrl-C (measured: still running 5 s after SIGINT), so no node uses it yet."""
    if kind == "events":
        try:
            from rclpy.experimental import EventsExecutor

            return EventsExecutor()
        except ImportError:  # pragma: no cover - older rclpy
            pass
    return SingleThreadedExecutor()


def run_node(name: str, make_node: Callable[[], object], args=None,
             executor: str = "single", schema=None) -> int:
    """Run ``make_node()`` until Ctrl-C or shutdown; exit 2 with one line on bad parameters.

    ``executor`` is ``"single"`` (rclpy's SingleThreadedExecutor) or ``"events"``
    (EventsExecutor where available). ``--help`` prints the parameters of ``schema`` (a
    halfcar.common.node_parameters.Schema) and exits without starting the node.
    """
    args = sys.argv if args is None else args
    from halfcar.common.node_parameters import node_help, wants_help

    if wants_help(args):
        if schema is None:  # this package's two nodes
            from . import config, monitor_config

            schema = {"estimator": config.SCHEMA,
                      "residual_monitor": monitor_config.SCHEMA}.get(name)
        rows = schema.help_rows() if schema is not None else []
        print(node_help(name, "halfcar_estimator", rows))
        return 0
    node = None
    try:
        rclpy.init(args=args)
        try:
            node = make_node()
        except InvalidParameterValueException as exc:
            reason = str(exc).partition("Reason: ")[2].rpartition(":")[0] or str(exc)
            print(f"{name}: rejected parameter: {reason}", file=sys.stderr, flush=True)
            return 2
        except InvalidParameterTypeException as exc:  # -p window:=2.5 for an integer
            print(f"{name}: rejected parameter: {exc}", file=sys.stderr, flush=True)
            return 2
        except ValueError as exc:  # ConfigError and the core's own checks
            print(f"{name}: rejected parameters: {exc}", file=sys.stderr, flush=True)
            return 2
        ex = _executor(executor)
        ex.add_node(node)
        ex.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except _impl.RCLError:  # rclpy exposes it from its C extension only
        # Ctrl-C's shutdown can land between two waits: the executor's next wait set then
        # meets a shut-down context. That is the same clean stop, not an error.
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
