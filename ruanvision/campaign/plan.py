"""Campaign plans: the steps of a sweep, as data, with their timing.

A plan is a tuple of :class:`Step` records, and each step is a sequence of
actions (:data:`Action`): heat, settle, capture, release, cool. One runner
(:mod:`ruanvision.campaign.runner`) executes them. Because a plan is data, a dry
run, its duration and the safety checks against the driver's limits need no
hardware, and a new protocol (a hysteresis sweep, a duty-cycle sweep) is a new
plan of the same actions, not a new runner.
"""

from __future__ import annotations

import dataclasses
import itertools
import random
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

from ..configs import Configuration, all_configurations, spring_names
from ..errors import CampaignError
from ..settings import CampaignSettings

_T = TypeVar("_T")


@dataclass(frozen=True)
class Heat:
    """Switch the step's springs (and only those) on, and keep them on at least ``min_s``.

    ``duty`` lists the springs heated below full power, as (spring, duty 0-1) pairs
    sorted by spring; every other spring of the step heats at full power. The
    runner sets each spring's duty (``DUTY``) before switching (``SET``). A
    configuration that heats nothing (rest) switches everything off and waits
    for nothing.
    """

    min_s: float
    duty: tuple[tuple[str, float], ...] = ()

    @classmethod
    def at(cls, min_s: float, duty: Mapping[str, float] | None = None) -> Heat:
        """``duty`` as a mapping spring -> 0-1; full power (1) is left out, so equal heats compare equal."""
        pairs = tuple(sorted((sp, round(float(d), 6)) for sp, d in (duty or {}).items()
                             if float(d) < 1.0))
        for sp, d in pairs:
            if not 0.0 <= d <= 1.0:
                raise CampaignError(f"the duty of spring {sp} must be 0-1, got {d!r}")
        return cls(min_s, pairs)


@dataclass(frozen=True)
class Settle:
    """Grab a frame every ``interval_s`` until the markers moved less than ``threshold_mm``
    over the last ``frames`` frames, or ``max_s`` after the springs went on."""

    max_s: float
    interval_s: float
    frames: int
    threshold_mm: float


@dataclass(frozen=True)
class Capture:
    """Grab and track ``frames`` frames, ``interval_s`` apart: the step's measurement."""

    frames: int
    interval_s: float


@dataclass(frozen=True)
class Release:
    """Switch every spring off."""


@dataclass(frozen=True)
class Cool:
    """Let the springs cool for ``s`` after their release (while the step is written)."""

    s: float


Action = Heat | Settle | Capture | Release | Cool


def measurement_actions(settings: CampaignSettings, heat_min_s: float, settle_max_s: float,
                        cool_s: float) -> tuple[Action, ...]:
    """The actions of one measurement of a configuration, timed by ``settings`` (the rig's
    ``[campaign]`` table) and the step's own heating, settling and cooling times."""
    s = settings
    return (Heat(heat_min_s), Settle(settle_max_s, s.settle_interval_s, s.settle_frames,
                                     s.settle_threshold_mm),
            Capture(s.frames, s.frame_interval_s), Release(), Cool(cool_s))


_ACTIONS: dict[str, type[Any]] = {"heat": Heat, "settle": Settle, "capture": Capture, "release": Release,
                                  "cool": Cool}


def action_to_dict(action: Action) -> dict[str, Any]:
    """``{"action": "heat", "min_s": 3.0, "duty": {"1A": 0.5}}``: how a journal keeps an action
    of a plan that is not the standard measurement (a heat at full power has no ``duty``)."""
    if isinstance(action, Heat):
        out: dict[str, Any] = {"action": "heat", "min_s": action.min_s}
        if action.duty:
            out["duty"] = dict(action.duty)
        return out
    return {"action": type(action).__name__.lower(), **dataclasses.asdict(action)}


def action_from_dict(d: Mapping[str, Any]) -> Action:
    kind = _ACTIONS.get(str(d.get("action")))
    if kind is None:
        raise CampaignError(f"unknown plan action {d.get('action')!r} (known: {', '.join(_ACTIONS)})")
    if kind is Heat:
        return Heat.at(float(d["min_s"]), d.get("duty"))
    action: Action = kind(**{k: v for k, v in d.items() if k != "action"})
    return action


def point_code(config: Configuration, duty: Mapping[str, float] | None = None) -> str:
    """A measured point: the configuration's code, and the springs heated below full power
    as ``@SPRING=PERCENT`` joined by ``+`` (``0/AB@2A=50+2B=25``; full power: just the code)."""
    low = [(sp, float(d)) for sp, d in sorted((duty or {}).items())
           if sp in config.springs and float(d) < 1.0]
    if not low:
        return config.code
    return config.code + "@" + "+".join(f"{sp}={100 * d:g}" for sp, d in low)


def parse_point(code: str, n_segments: int) -> tuple[Configuration, dict[str, float]]:
    """Inverse of :func:`point_code`: the configuration and the duty (0-1) of every spring it heats."""
    text, _, duties = code.partition("@")
    config = Configuration.parse(text, n_segments)
    duty = {sp: 1.0 for sp in config.springs}
    for part in filter(None, duties.split("+")):
        sp, eq, pct = part.partition("=")
        if not eq or sp not in duty:
            raise CampaignError(f"point {code!r}: {part!r} is not SPRING=PERCENT of a spring it heats")
        try:
            duty[sp] = float(pct) / 100.0
        except ValueError:
            raise CampaignError(f"point {code!r}: {pct!r} is not a percentage") from None
    return config, duty


def _first(actions: Sequence[Action], kind: type[Any]) -> Any:
    return next((a for a in actions if isinstance(a, kind)), None)


@dataclass(frozen=True)
class Step:
    """One measurement of one configuration: its actions, in order.

    The runner measures a step again (bounded) when its frames are not good;
    every attempt runs the actions up to :class:`Release`, the cooling after the
    last one.
    """

    index: int  # 0-based position in the plan
    config: Configuration
    repeat: int  # 1-based
    actions: tuple[Action, ...]

    @property
    def heats(self) -> bool:
        return not self.config.is_rest

    @property
    def duty(self) -> dict[str, float]:
        """Duty (0-1) of every spring the step heats (1 = full power)."""
        heat = _first(self.actions, Heat)
        low = dict(heat.duty) if heat is not None else {}
        return {sp: low.get(sp, 1.0) for sp in self.config.springs}

    @property
    def point(self) -> str:
        """The measured point: configuration and duties (:func:`point_code`)."""
        return point_code(self.config, self.duty)

    @property
    def holds(self) -> bool:
        """The step ends with its springs still on (no release): the next step takes them over,
        so that it is measured coming from this one (a hysteresis path)."""
        return self.heats and not any(isinstance(a, Release) for a in self.actions)

    @property
    def heat_min_s(self) -> float:
        heat = _first(self.actions, Heat)
        return heat.min_s if heat is not None else 0.0

    @property
    def settle_max_s(self) -> float:
        settle = _first(self.actions, Settle)
        return settle.max_s if settle is not None else 0.0

    @property
    def cool_s(self) -> float:
        """Cooling after this step's springs are released."""
        return sum(a.s for a in self.actions if isinstance(a, Cool))

    @property
    def capture(self) -> Capture:
        return _first(self.actions, Capture) or Capture(0, 0.0)

    def with_cool_s(self, cool_s: float) -> Step:
        """The same step with ``cool_s`` of cooling after it."""
        kept = tuple(a for a in self.actions if not isinstance(a, Cool))
        return dataclasses.replace(self, actions=(*kept, Cool(cool_s)))

    def to_dict(self) -> dict[str, object]:
        out: dict[str, object] = {"index": self.index, "config": self.config.code, "repeat": self.repeat,
                                  "heat_min_s": self.heat_min_s, "settle_max_s": self.settle_max_s,
                                  "cool_s": self.cool_s}
        if self.point != self.config.code:
            out["point"] = self.point
        if self.holds:
            out["holds"] = True
        return out

    def is_standard(self, settings: CampaignSettings) -> bool:
        """Whether this is the standard measurement (:func:`measurement_actions`) of ``settings``."""
        return self.actions == measurement_actions(settings, self.heat_min_s, self.settle_max_s,
                                                   self.cool_s)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], n_segments: int, settings: CampaignSettings) -> Step:
        """A step of a journal's plan: its own ``actions`` if it lists them, else the standard
        measurement with its timing, its frames timed by the journal's settings."""
        config = Configuration.parse(str(d["config"]), n_segments)
        if "actions" in d:
            actions = tuple(action_from_dict(a) for a in d["actions"])
        else:
            actions = measurement_actions(settings, float(d["heat_min_s"]), float(d["settle_max_s"]),
                                          float(d["cool_s"]))
        return cls(int(d["index"]), config, int(d["repeat"]), actions)


@dataclass(frozen=True)
class Plan:
    steps: tuple[Step, ...]
    settings: CampaignSettings
    notes: tuple[str, ...] = ()  # what the dry run says about how the plan was made

    def __len__(self) -> int:
        return len(self.steps)

    def step_duration_s(self, step: Step, *, worst: bool = False) -> float:
        """Robot time a step takes: nominal (settled at the first chance) or worst case."""
        settle = _first(step.actions, Settle)
        capture = (step.capture.frames - 1) * step.capture.interval_s
        if worst:
            heat = step.settle_max_s
        else:
            heat = ((step.heat_min_s if step.heats else 0.0)
                    + ((settle.frames - 1) * settle.interval_s if settle is not None else 0.0))
        return heat + capture + step.cool_s

    def duration_s(self, *, worst: bool = False, start: int = 0) -> float:
        """Total robot time from step ``start`` on (retries not counted)."""
        return sum(self.step_duration_s(st, worst=worst) for st in self.steps[start:])

    def _on_worst_s(self, step: Step) -> float:
        return step.settle_max_s + (step.capture.frames - 1) * step.capture.interval_s if step.heats else 0.0

    def on_times_s(self) -> list[dict[str, float]]:
        """Per step, how long each of its springs has been on (worst case) when the step ends:
        a spring held on from the step before carries its time over."""
        out: list[dict[str, float]] = []
        prev: dict[str, float] = {}
        held = False
        for st in self.steps:
            worst = self._on_worst_s(st)
            now = {sp: (prev.get(sp, 0.0) if held else 0.0) + worst for sp in st.config.springs}
            out.append(now)
            prev, held = now, st.holds
        return out

    def max_on_time_s(self) -> float:
        """Longest a spring can stay on in this plan (heating, worst case, plus capture; summed
        over the steps it is held on through)."""
        return max((t for step in self.on_times_s() for t in step.values()), default=0.0)

    def check_limits(self, max_on_s: float | None, min_cool_s: float | None) -> None:
        """Refuse a plan that would make the driver cut a spring or refuse to heat it."""
        if max_on_s is not None and self.max_on_time_s() > max_on_s:
            raise CampaignError(
                f"the plan keeps springs on up to {self.max_on_time_s():.1f} s but the driver cuts "
                f"them at {max_on_s:.1f} s: lower campaign.settle_max_s or the frame count")
        if min_cool_s is not None:
            # Walk the plan at its nominal pace: a spring may heat again only once the
            # driver's cool-down since its release has passed.
            released: dict[str, tuple[float, int]] = {}
            t = 0.0
            on: set[str] = set()
            for st in self.steps:
                for spring in on - set(st.config.springs):  # switched off as this step starts
                    released[spring] = (t, st.index - 1)
                for spring in st.config.springs:
                    if spring in on:
                        continue  # held on from the step before: no new heating
                    if spring in released and t - released[spring][0] < min_cool_s:
                        raise CampaignError(
                            f"step {st.index} ({st.config.code}) reheats spring {spring} "
                            f"{t - released[spring][0]:.1f} s after step {released[spring][1]} "
                            f"released it, but the driver holds a {min_cool_s:.1f} s cool-down: "
                            "raise campaign.cool_s or return to rest between configurations")
                t += self.step_duration_s(st) - st.cool_s
                if st.holds:
                    on = set(st.config.springs)
                else:
                    for spring in st.config.springs:
                        released[spring] = (t, st.index)
                    on = set()
                t += st.cool_s

    def check_pwm(self, pwm_mask: int) -> None:
        """Refuse a plan that heats a spring below full power on a pin without PWM."""
        for st in self.steps:
            names = spring_names(st.config.n_segments)
            for sp, d in st.duty.items():
                if 0.0 < d < 1.0 and not pwm_mask >> names.index(sp) & 1:
                    raise CampaignError(f"step {st.index} ({st.point}) heats spring {sp} at "
                                        f"{100 * d:g} % but its pin on the driver has no PWM")

    def to_dict(self) -> list[dict[str, object]]:
        """The plan as the journal keeps it; a step that is not the standard measurement lists
        its actions too."""
        return [st.to_dict() if st.is_standard(self.settings)
                else {**st.to_dict(), "actions": [action_to_dict(a) for a in st.actions]}
                for st in self.steps]

    def describe(self, *, start: int = 0) -> str:
        """The dry run: every step and the plan's duration."""
        width = max([10, *(len(st.point) for st in self.steps[start:])])
        lines = [f"{'step':>5}  {'point':{width}s} {'repeat':>6}  {'heat s':>6} {'cool s':>6}"]
        for st in self.steps[start:]:
            heat = f"{st.heat_min_s:g}+" if st.heats else "-"
            cool = "held" if st.holds else f"{st.cool_s:g}"
            lines.append(f"{st.index:5d}  {st.point:{width}s} {st.repeat:6d}  {heat:>6} {cool:>6}")
        nominal, worst = self.duration_s(start=start), self.duration_s(worst=True, start=start)
        lines.append(f"{len(self.steps) - start} step(s); robot time {format_duration(nominal)} "
                     f"(at most {format_duration(worst)} without retries); springs on at most "
                     f"{self.max_on_time_s():.1f} s at a time")
        if any(st.holds for st in self.steps[start:]):
            lines.append("'held': the springs stay on into the next step, which is measured coming "
                         "from this one (no cooling between)")
        lines += [f"note: {n}" for n in self.notes]
        return "\n".join(lines)


def format_duration(seconds: float) -> str:
    seconds = round(seconds)
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s"


def build_plan(n_segments: int, settings: CampaignSettings,
               configs: Sequence[Configuration] | None = None, *, repeats: int | None = None,
               order: str | None = None, seed: int | None = None,
               return_to_rest: bool | None = None, spring_cooldown_s: float = 8.0) -> Plan:
    """The sweep: ``configs`` (all 7**n by default) ``repeats`` times, listed or shuffled.

    Arguments left ``None`` come from ``settings`` (the rig's ``[campaign]`` table).
    Without returning to rest, a step waits before reheating a spring only as long
    as the driver's cool-down (``spring_cooldown_s``, 8 s on the shipped firmware) needs.
    """
    configs = list(configs) if configs is not None else list(all_configurations(n_segments))
    if not configs:
        raise CampaignError("the plan has no configuration to measure")
    for c in configs:
        if c.n_segments != n_segments:
            raise CampaignError(f"configuration {c.code!r} is not for a {n_segments}-segment robot")
    to_rest = settings.return_to_rest if return_to_rest is None else return_to_rest
    sequence = _repeated(configs, settings, repeats, order, seed)
    steps = []
    for i, (config, r) in enumerate(sequence):
        if config.is_rest:
            cool = 0.0  # nothing was heated
        elif to_rest or i + 1 == len(sequence):
            cool = settings.cool_s
        else:
            cool = 0.0  # straight on; the cool-down of reused springs is added below
        steps.append(Step(i, config, r, measurement_actions(settings, settings.heat_min_s,
                                                             settings.settle_max_s, cool)))
    plan = Plan(tuple(steps), settings)
    if not to_rest:
        plan = _hold_cooldowns(plan, spring_cooldown_s)
    return plan


def _repeated(items: Sequence[_T], settings: CampaignSettings, repeats: int | None,
              order: str | None, seed: int | None) -> list[tuple[_T, int]]:
    """``items`` ``repeats`` times, each round listed or shuffled, with its repeat number
    (1 first); arguments left ``None`` come from ``settings``."""
    repeats = settings.repeats if repeats is None else repeats
    order = settings.order if order is None else order
    if repeats < 1:
        raise CampaignError(f"repeats must be at least 1, got {repeats!r}")
    if order not in ("listed", "shuffled"):
        raise CampaignError(f"order must be 'listed' or 'shuffled', got {order!r}")
    rng = random.Random(settings.seed if seed is None else seed)
    sequence: list[tuple[_T, int]] = []
    for r in range(1, repeats + 1):
        batch = list(items)
        if order == "shuffled":
            rng.shuffle(batch)
        sequence += [(item, r) for item in batch]
    return sequence


def _hold_cooldowns(plan: Plan, cooldown_s: float) -> Plan:
    """Lengthen the pause before any step that reheats a spring released less than
    ``cooldown_s`` before it (at the plan's nominal pace), so the driver never refuses it."""
    steps = list(plan.steps)
    released: dict[str, float] = {}
    t = 0.0
    for i, st in enumerate(steps):
        # Half a second of margin: the runner's pace is the nominal one only to within jitter.
        wait = max((cooldown_s + 0.5 - (t - released[sp]) for sp in st.config.springs
                    if sp in released), default=0.0)
        if wait > 0 and i > 0:
            prev = steps[i - 1]
            steps[i - 1] = prev.with_cool_s(prev.cool_s + wait)
            t += wait
        t += plan.step_duration_s(st) - st.cool_s
        for sp in st.config.springs:
            released[sp] = t
        t += st.cool_s
    return Plan(tuple(steps), plan.settings)


#: Duty levels (percent) of the duty and hysteresis sweeps by default.
DEFAULT_DUTY_LEVELS_PCT = (25.0, 50.0, 75.0, 100.0)
PLAN_KINDS = ("standard", "duty", "hysteresis")
#: Seconds of a held path kept below the driver's on-time limit: the commands, and writing
#: the held step's frames on the real rig, take time with the springs on.
HELD_MARGIN_S = 2.0


def _levels(levels_pct: Sequence[float]) -> tuple[float, ...]:
    """Sorted, distinct duty levels as fractions; 0 (rest) is measured once anyway, so it goes."""
    out = sorted({round(float(v), 6) for v in levels_pct})
    bad = [v for v in out if not 0.0 <= v <= 100.0]
    if bad:
        raise CampaignError(f"duty levels are percentages 0-100, got {bad[0]:g}")
    fractions = tuple(v / 100.0 for v in out if v > 0)
    if not fractions:
        raise CampaignError("the duty levels list no level above 0 %")
    return fractions


def _pwm_springs(n_segments: int, pwm_mask: int) -> tuple[set[str], list[str]]:
    names = spring_names(n_segments)
    pwm = {sp for i, sp in enumerate(names) if pwm_mask >> i & 1}
    return pwm, [sp for sp in names if sp not in pwm]


def _no_pwm_note(no_pwm: Sequence[str]) -> tuple[str, ...]:
    if not no_pwm:
        return ()
    return (f"spring(s) {' '.join(no_pwm)} have no PWM pin on the driver: swept on/off only "
            "(full power), never at a duty in between",)


def _duty_grid(config: Configuration, levels: Sequence[float], pwm: set[str]) -> list[dict[str, float]]:
    """Every combination of the levels over the springs ``config`` heats (non-PWM: full only)."""
    per = [[lv for lv in levels] if sp in pwm else [1.0] for sp in config.springs]
    return [dict(zip(config.springs, combo, strict=True)) for combo in itertools.product(*per)]


def segment_sweep_configs(n_segments: int) -> list[Configuration]:
    """Each spring alone, then the pairs a segment allows (AB, BC, CA), base segment first."""
    singles, pairs = [], []
    for k in range(n_segments):
        for state in ("A", "B", "C"):
            singles.append(Configuration(tuple(state if i == k else "0" for i in range(n_segments))))
        for state in ("AB", "BC", "CA"):
            pairs.append(Configuration(tuple(state if i == k else "0" for i in range(n_segments))))
    return singles + pairs


def build_duty_plan(n_segments: int, settings: CampaignSettings,
                    configs: Sequence[Configuration] | None = None, *,
                    levels_pct: Sequence[float] = DEFAULT_DUTY_LEVELS_PCT, pwm_mask: int = 0x3F,
                    repeats: int | None = None, order: str | None = None,
                    seed: int | None = None) -> Plan:
    """The duty sweep: rest once, then every configuration (default: each spring alone and the
    pairs a segment allows) at every combination of the duty levels over its springs, each
    measured from rest (heat, settle, capture, release, cool: the standard timing).

    ``pwm_mask`` (bit per spring, as the driver's handshake reports it) says which springs
    can take a duty between 0 and 1; the others are swept on/off only, as the plan's notes say.
    """
    levels = _levels(levels_pct)
    configs = list(configs) if configs is not None else segment_sweep_configs(n_segments)
    pwm, no_pwm = _pwm_springs(n_segments, pwm_mask)
    points: list[tuple[Configuration, dict[str, float]]] = [(Configuration.rest(n_segments), {})]
    for c in configs:
        if c.n_segments != n_segments:
            raise CampaignError(f"configuration {c.code!r} is not for a {n_segments}-segment robot")
        if not c.is_rest:
            points += [(c, d) for d in _duty_grid(c, levels, pwm)]
    steps = _sequence(points, settings, repeats, order, seed)
    return Plan(tuple(steps), settings, _no_pwm_note([sp for sp in no_pwm if any(
        sp in c.springs for c in configs)]))


def _sequence(points: Sequence[tuple[Configuration, Mapping[str, float]]], settings: CampaignSettings,
              repeats: int | None, order: str | None, seed: int | None) -> list[Step]:
    """Standard measurements (from rest) of ``points``, repeated and ordered as the settings say."""
    steps = []
    for i, ((config, duty), r) in enumerate(_repeated(points, settings, repeats, order, seed)):
        actions = measurement_actions(settings, settings.heat_min_s, settings.settle_max_s,
                                      0.0 if config.is_rest else settings.cool_s)
        steps.append(Step(i, config, r, (Heat.at(settings.heat_min_s, duty), *actions[1:])))
    return steps


def build_hysteresis_plan(n_segments: int, settings: CampaignSettings, *,
                          levels_pct: Sequence[float] = DEFAULT_DUTY_LEVELS_PCT,
                          pwm_mask: int = 0x3F, max_on_s: float = 15.0,
                          repeats: int | None = None) -> Plan:
    """Loading and unloading paths, so that the same point is measured from both sides.

    - Duty: every PWM spring at every level below full power, first from rest (loading,
      the levels going up), then coming down from full power with the spring held on
      (unloading: a step at 100 % whose spring stays on into the step at the level,
      the levels going down).
    - Configurations: for every pair of springs a segment allows (X, Y), the sequences
      X -> XY -> Y and Y -> XY -> X with the springs held on between the steps, so XY
      is measured coming from X and from Y, and X and Y from rest and from XY.

    A path ends with a release and the usual cooling, so every path starts from rest.
    The board's on-time limit (``max_on_s``) bounds a spring held through a path: the
    steps of a path settle for at most what keeps it under the limit, with a margin
    (:data:`HELD_MARGIN_S`).
    """
    levels = [lv for lv in _levels(levels_pct) if lv < 1.0]
    pwm, no_pwm = _pwm_springs(n_segments, pwm_mask)
    repeats = settings.repeats if repeats is None else repeats
    if repeats < 1:
        raise CampaignError(f"repeats must be at least 1, got {repeats!r}")
    s = settings
    capture_s = (s.frames - 1) * s.frame_interval_s
    # A spring is held through at most two steps of any path below.
    settle_max = min(s.settle_max_s, (max_on_s - HELD_MARGIN_S) / 2 - capture_s)
    if settle_max < s.heat_min_s + (s.settle_frames - 1) * s.settle_interval_s:
        raise CampaignError(
            f"two held steps cannot settle within the driver's {max_on_s:g} s on-time limit: "
            "lower campaign.heat_min_s, settle_frames or frames")
    paths: list[list[tuple[Configuration, dict[str, float]]]] = []
    singles = [c for c in segment_sweep_configs(n_segments) if len(c.springs) == 1]
    pulse = [c for c in singles if c.springs[0] in pwm]
    for lv in levels:  # loading: from rest, going up
        paths += [[(c, {c.springs[0]: lv})] for c in pulse]
    for lv in reversed(levels):  # unloading: from full power, going down
        paths += [[(c, {}), (c, {c.springs[0]: lv})] for c in pulse]
    for c in segment_sweep_configs(n_segments):
        if len(c.springs) != 2:
            continue
        k = next(i for i, st in enumerate(c.states) if st != "0")
        x, y = (Configuration(tuple(letter if i == k else "0" for i in range(n_segments)))
                for letter in c.states[k])
        paths += [[(x, {}), (c, {}), (y, {})], [(y, {}), (c, {}), (x, {})]]
    steps: list[Step] = []
    rest = Configuration.rest(n_segments)
    for r in range(1, repeats + 1):
        steps.append(Step(len(steps), rest, r, measurement_actions(s, s.heat_min_s, settle_max, 0.0)))
        for path in paths:
            for i, (config, duty) in enumerate(path):
                measure = measurement_actions(s, s.heat_min_s, settle_max, s.cool_s)
                actions = (Heat.at(s.heat_min_s, duty), *measure[1:])
                if i + 1 < len(path):
                    actions = actions[:3]  # heat, settle, capture: held into the next step
                steps.append(Step(len(steps), config, r, actions))
    notes = ["each duty level is measured from rest (loading) and coming down from full power "
             "(unloading); the on-time limit keeps a held path to two steps a spring"]
    if levels and not pulse:
        notes.append("no spring has a PWM pin: only the configuration sequences are swept")
    return Plan(tuple(steps), settings, (*notes, *_no_pwm_note(no_pwm)))
