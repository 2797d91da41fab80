"""Every command-line option of ctrlgraph's processes, defined once.

Each group is an ``argparse`` parent parser (``add_help=False``) that a command includes with
``parents=[...]``; choices come from the ``Literal`` types of the configuration and defaults from
the configuration dataclasses, so that a default changed there is the default everywhere. Each
group comes with the function that turns parsed arguments into the configuration object, and
the inverse that turns a configuration back into the flags of a child process
(:func:`coordinator_argv`, :func:`zenoh_argv`): what a parent starts is exactly what it was
asked for (tests check the round trip).

Zenoh flags follow zenoh's own examples (``--mode --connect --listen --config``); the Rerun flag
means the same on every command (:func:`rerun_parser`).
"""

from __future__ import annotations

import argparse
import dataclasses
import decimal
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any, get_args

from coordinator.anchor import Criterion
from coordinator.control_graph import AnchorStrategy
from coordinator.core import CoordinatorConfig
from coordinator.folding import Bound, FoldError, Objective
from coordinator.risk import PolicyError, RiskPolicy
from protocol.keys import InvalidChunkError, validate_chunk

if TYPE_CHECKING:
    from ctrlgraph.runtime.zenoh_transport import ZenohOptions

__all__ = [
    "LOG_LEVELS",
    "coordinator_argv",
    "coordinator_config",
    "coordinator_parser",
    "estimator_argv",
    "estimator_parser",
    "estimator_settings",
    "identifier",
    "logging_parser",
    "non_negative_float",
    "positive_float",
    "positive_int",
    "rerun_parser",
    "rerun_target",
    "selection_parser",
    "zenoh_argv",
    "zenoh_options",
    "zenoh_parser",
]

LOG_LEVELS = ("debug", "info", "warning", "error")
MODES = ("peer", "client", "router")


def _default(cls: type[Any], name: str) -> Any:
    """The default of dataclass field ``name`` (calling its factory if it has one)."""
    for item in dataclasses.fields(cls):
        if item.name == name:
            if item.default is not dataclasses.MISSING:
                return item.default
            if item.default_factory is not dataclasses.MISSING:
                return item.default_factory()
    raise KeyError(name)


# -- value types: a bad value is one clear argparse error line, never a traceback -------------


def _checked(convert: Callable[[str], Any], test: Callable[[Any], bool], what: str) -> Any:
    def parse(text: str) -> Any:
        try:
            value = convert(text)
        except (ValueError, ArithmeticError):  # decimal's InvalidOperation is arithmetic
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None
        if not test(value):
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}")
        return value

    parse.__name__ = what
    return parse


def _milliseconds(seconds: float) -> decimal.Decimal:
    """``seconds`` in milliseconds, exactly (so that :func:`_seconds` gives ``seconds`` back)."""
    with decimal.localcontext(prec=200):
        return decimal.Decimal(seconds) * 1000


def _seconds(milliseconds: decimal.Decimal) -> float:
    """Milliseconds to the nearest float of seconds."""
    with decimal.localcontext(prec=200):
        return float(milliseconds / 1000)


def _milliseconds_text(seconds: float) -> str:
    """The shortest ``--debounce-ms`` text that gives ``seconds`` back exactly (``15.0``)."""
    short = repr(seconds * 1000.0)
    if _seconds(decimal.Decimal(short)) == seconds:
        return short
    return str(_milliseconds(seconds))


positive_float = _checked(float, lambda v: 0.0 < v < float("inf"), "a positive number")
non_negative_float = _checked(float, lambda v: 0.0 <= v < float("inf"), "a number >= 0")
non_negative_ms = _checked(decimal.Decimal, lambda v: v.is_finite() and v >= 0, "a number >= 0")
positive_int = _checked(int, lambda v: v > 0, "a positive integer")


def identifier(text: str) -> str:
    """A team name or robot id usable as one Zenoh key chunk (argparse type)."""
    try:
        return validate_chunk(text, "id")
    except InvalidChunkError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _objective_text(text: str) -> str:
    try:
        Objective.parse(text)
    except FoldError as err:
        raise argparse.ArgumentTypeError(str(err)) from None
    return text.strip()


def _bound(text: str) -> Bound:
    try:
        return Bound.parse(text)
    except FoldError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _policy(text: str) -> RiskPolicy:
    try:
        return RiskPolicy.parse(text)
    except PolicyError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


# -- anchor selection: select, sim, agent, coordinator, up ------------------------------------


def selection_parser(*, fused: bool = False) -> argparse.ArgumentParser:
    """``--objective --non-accumulating --criterion --policy --strategy --bound``.

    ``fused``: ``--criterion`` also offers ``fused-mean`` and ``fused-max`` (the live
    coordinator's fused anchor, docs/fusion.md).
    """
    parser = argparse.ArgumentParser(add_help=False)
    group = parser.add_argument_group("anchor selection")
    objective: Objective = _default(CoordinatorConfig, "objective")
    group.add_argument(
        "--objective",
        type=_objective_text,
        default=str(objective),
        help="error (metres), hops, cost:<factor> such as cost:latency_ms, or a weighted sum "
        f"of cost factors such as cost:power_a=1,latency_ms=0.01 (default {objective})",
    )
    group.add_argument(
        "--non-accumulating",
        action="store_true",
        help="the factor does not add up along chains (e.g. power): minimum arborescence",
    )
    criterion: Criterion = _default(CoordinatorConfig, "criterion")
    choices: tuple[str, ...] = get_args(Criterion)
    fused_help = ""
    if fused:
        from coordinator.crlb import FUSED_CRITERIA

        choices += FUSED_CRITERIA
        fused_help = (
            "; fused-mean / fused-max: the anchor minimising the mean / largest posterior "
            "variance under the fused estimator"
        )
    group.add_argument(
        "--criterion",
        choices=choices,
        default=criterion,
        help=f"mean (S_v) or max (M_v) accumulated value; for a non-accumulating objective "
        f"the tree's total or its largest edge (bottleneck){fused_help} (default {criterion})",
    )
    policy: RiskPolicy = _default(CoordinatorConfig, "policy")
    group.add_argument(
        "--policy",
        type=_policy,
        default=policy,
        help="neutral, averse[:alpha] (0 < alpha < 1) or seeking[:beta] (0 <= beta < 1; "
        f"seeking:0 is the pure minimum) (default {policy})",
    )
    group.add_argument(
        "--bound",
        type=_bound,
        action="append",
        default=[],
        metavar="error:LIMIT|cost:FACTOR:LIMIT",
        help="leave out every edge whose folded error (metres) or cost factor exceeds LIMIT, "
        "before the selection (repeatable)",
    )
    strategy: AnchorStrategy = _default(CoordinatorConfig, "strategy")
    group.add_argument(
        "--strategy",
        choices=get_args(AnchorStrategy),
        default=strategy,
        help=f"optimal, or min-id: the lowest-id baseline (default {strategy})",
    )
    return parser


def coordinator_parser() -> argparse.ArgumentParser:
    """:func:`selection_parser`'s flags plus ``--hysteresis --debounce-ms --drift-threshold``."""
    parser = argparse.ArgumentParser(add_help=False, parents=[selection_parser(fused=True)])
    group = parser.add_argument_group("coordinator")
    hysteresis: float = _default(CoordinatorConfig, "hysteresis")
    group.add_argument(
        "--hysteresis",
        type=non_negative_float,
        default=hysteresis,
        help=f"keep the anchor unless beaten by this relative margin (default {hysteresis:g}; "
        "0 is the thesis's Algorithm 1)",
    )
    debounce_s: float = _default(CoordinatorConfig, "debounce_s")
    group.add_argument(
        "--debounce-ms",
        type=non_negative_ms,
        default=_milliseconds(debounce_s),
        help=f"recompute once changes stop for this long (default {debounce_s * 1000:g} ms)",
    )
    drift: float = _default(CoordinatorConfig, "drift_threshold")
    group.add_argument(
        "--drift-threshold",
        type=positive_float,
        default=drift,
        help=f"relative edge-weight drift that triggers a recompute (default {drift:g})",
    )
    return parser


def coordinator_config(
    args: argparse.Namespace, *, team: str, candidate_id: str
) -> CoordinatorConfig:
    """The :class:`CoordinatorConfig` of :func:`coordinator_parser`'s flags."""
    return CoordinatorConfig(
        team=team,
        candidate_id=candidate_id,
        objective=Objective.parse(args.objective, accumulating=not args.non_accumulating),
        criterion=args.criterion,
        policy=args.policy,
        strategy=args.strategy,
        hysteresis=args.hysteresis,
        debounce_s=_seconds(args.debounce_ms),
        drift_threshold=args.drift_threshold,
        bounds=tuple(args.bound or ()),
    )


def coordinator_argv(config: CoordinatorConfig) -> list[str]:
    """The flags that make a child's :func:`coordinator_config` equal ``config``."""
    policy = config.policy
    policy_text = policy.kind if policy.level is None else f"{policy.kind}:{policy.level!r}"
    argv = ["--objective", str(config.objective)]
    if not config.objective.accumulating:
        argv.append("--non-accumulating")
    argv += ["--criterion", config.criterion, "--policy", policy_text]
    argv += ["--strategy", config.strategy, "--hysteresis", repr(config.hysteresis)]
    argv += ["--debounce-ms", _milliseconds_text(config.debounce_s)]
    argv += ["--drift-threshold", repr(config.drift_threshold)]
    for bound in config.bounds:
        argv += ["--bound", str(bound)]
    return argv


# -- the agent's estimator: agent, up, sim ----------------------------------------------------


def _gate_text(text: str) -> float | None:
    if text.strip().lower() == "off":
        return None
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a probability or 'off'") from None
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"{text!r}: the gate's probability must be in (0, 1)")
    return value


def estimator_parser() -> argparse.ArgumentParser:
    """``--estimator --correct-bias --gate``: how an agent estimates (docs/fusion.md)."""
    from agent.core import AgentConfig, EstimatorName

    parser = argparse.ArgumentParser(add_help=False)
    group = parser.add_argument_group("estimator")
    estimator: str = _default(AgentConfig, "estimator")
    group.add_argument(
        "--estimator",
        choices=get_args(EstimatorName),
        default=estimator,
        help="tree: the thesis's hop-by-hop alignment; fused: every monitoring measurement of "
        f"the team, the tree as bootstrap and fallback (default {estimator})",
    )
    group.add_argument(
        "--correct-bias",
        action="store_true",
        help="remove the known range bias of sensor models that have one (Kinect, cameras) from "
        "each detection before its track",
    )
    gate: float | None = _default(AgentConfig, "gate_probability")
    group.add_argument(
        "--gate",
        type=_gate_text,
        default=gate,
        metavar="PROBABILITY|off",
        help="innovation gating: reject detections (and, fused, measurements) beyond the "
        "chi-square quantile of this probability, e.g. 0.9999 (default "
        f"{'off' if gate is None else gate})",
    )
    return parser


def estimator_settings(args: argparse.Namespace) -> dict[str, Any]:
    """The :class:`~agent.core.AgentConfig` fields of :func:`estimator_parser`'s flags."""
    return {
        "estimator": args.estimator,
        "correct_bias": bool(args.correct_bias),
        "gate_probability": args.gate,
    }


def estimator_argv(settings: Mapping[str, Any]) -> list[str]:
    """The flags that make a child's :func:`estimator_settings` equal ``settings``."""
    argv = ["--estimator", str(settings.get("estimator", "tree"))]
    if settings.get("correct_bias"):
        argv.append("--correct-bias")
    gate = settings.get("gate_probability")
    argv += ["--gate", "off" if gate is None else repr(float(gate))]
    return argv


# -- Zenoh -------------------------------------------------------------------------------------


def zenoh_parser(*, default_lease_ms: int | None = None) -> argparse.ArgumentParser:
    """Zenoh's example flags (``--mode --connect --listen --config``), ``--lease-ms``, scouting."""
    from ctrlgraph.runtime.zenoh_transport import DEFAULT_LEASE_MS

    if default_lease_ms is None:
        default_lease_ms = DEFAULT_LEASE_MS
    parser = argparse.ArgumentParser(add_help=False)
    group = parser.add_argument_group("zenoh")
    group.add_argument("--mode", choices=MODES, default="peer")
    group.add_argument(
        "-e", "--connect", action="append", default=[], metavar="ENDPOINT", help="repeatable"
    )
    group.add_argument(
        "-l", "--listen", action="append", default=[], metavar="ENDPOINT", help="repeatable"
    )
    group.add_argument(
        "-c",
        "--config",
        default=None,
        metavar="FILE",
        help="zenoh JSON5 config; the endpoint and lease flags are inserted into it "
        "(e.g. a principal's file from ctrlgraph secure init)",
    )
    group.add_argument(
        "--lease-ms",
        type=positive_int,
        default=default_lease_ms,
        help=f"liveliness lease this process announces (default {default_lease_ms} ms)",
    )
    group.add_argument(
        "--multicast-scouting",
        choices=("on", "off"),
        default=None,
        help="default: the --config file's own setting if it has one; else off when endpoints "
        "are given (flags or the file), zenoh's default (on) otherwise",
    )
    return parser


def zenoh_options(args: argparse.Namespace) -> ZenohOptions:
    """:class:`ZenohOptions` from :func:`zenoh_parser`'s flags."""
    from ctrlgraph.runtime.zenoh_transport import ZenohOptions

    multicast = None if args.multicast_scouting is None else args.multicast_scouting == "on"
    return ZenohOptions(
        mode=args.mode,
        connect=tuple(args.connect),
        listen=tuple(args.listen),
        config_file=args.config,
        lease_ms=args.lease_ms,
        multicast_scouting=multicast,
    )


def zenoh_argv(options: ZenohOptions) -> list[str]:
    """The flags that make a child's :func:`zenoh_options` equal ``options``."""
    argv = ["--mode", options.mode, "--lease-ms", str(options.lease_ms)]
    for endpoint in options.connect:
        argv += ["--connect", endpoint]
    for endpoint in options.listen:
        argv += ["--listen", endpoint]
    if options.config_file is not None:
        argv += ["--config", options.config_file]
    if options.multicast_scouting is not None:
        argv += ["--multicast-scouting", "on" if options.multicast_scouting else "off"]
    return argv


# -- Rerun and logging -------------------------------------------------------------------------


def rerun_parser() -> argparse.ArgumentParser:
    """``--rerun [TARGET]`` and ``--rrd FILE``: the same meaning on every command."""
    parser = argparse.ArgumentParser(add_help=False)
    group = parser.add_argument_group("rerun").add_mutually_exclusive_group()
    group.add_argument(
        "--rerun",
        nargs="?",
        const="spawn",
        default=None,
        metavar="TARGET",
        help="log to Rerun: spawn a viewer (no TARGET), 'connect' to the local one, a "
        "rerun+http:// URL, or a FILE.rrd to save",
    )
    group.add_argument("--rrd", default=None, metavar="FILE", help="save a recording to FILE")
    return parser


def rerun_target(args: argparse.Namespace) -> str | None:
    """Where :func:`rerun_parser`'s flags send the recording (``None``: no recording)."""
    target: str | None = args.rrd if args.rrd is not None else args.rerun
    return target


def logging_parser(default: str = "info") -> argparse.ArgumentParser:
    """``--log-level``."""
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument(
        "--log-level", type=str.lower, choices=LOG_LEVELS, default=default, help=f"({default})"
    )
    return parser
