"""The documents a campaign emits, and how they reach their subscribers.

The runner (and the session around it) emits frozen documents, in this order::

    Plan                      the campaign record: rig, settings, plan (once per run)
    Event                     start or resume, the rest check, ... end or interrupted
    per step:
      StepStarted             the step begins
      Stage                   what it does now (heat, settle, capture, cool...): progress only
      CapturedFrame           each kept frame: tracked markers and the JPEGs (after the release)
      Measurement             the step's record, as the journal keeps it
      StepEnded               the step is committed and its springs have cooled

A subscriber is any callable taking a document (and a ``close()``). The
:class:`Dispatcher` gives every document to one critical subscriber first: the
journal (:class:`~ruanvision.campaign.outputs.JournalWriter`), which writes the
frames and the step record to disk and syncs them. Only then do the others see
it, and a step's :class:`CapturedFrame` documents are held back until its :class:`Measurement`
is committed, so that no output ever shows a step the journal lacks. A failure
of the critical subscriber stops the campaign; a failure of any other (the
Rerun recording, ``measurements.csv``, the progress display: all rebuilt from
the journal on resume) is logged and the campaign goes on.
"""

from __future__ import annotations

import contextlib
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from .journal import now_iso
from .plan import Step
from .records import FrameRecord, StepRecord

log = logging.getLogger("ruanvision.campaign")


@dataclass(frozen=True)
class Plan:
    """A run of the campaign begins: ``header`` is its record (the journal's first line)."""

    header: Mapping[str, Any]


@dataclass(frozen=True)
class Event:
    """Something that happened to the campaign: ``kind`` start, resume, rest_check,
    interrupted, end; journalled with ``detail`` and ``fields``.

    ``text`` is the recording's log line (default ``"<kind>: <detail>"``) at ``level``
    (INFO, WARN, ERROR).
    """

    kind: str
    detail: str
    fields: Mapping[str, Any] = field(default_factory=dict)
    time: str = field(default_factory=now_iso)
    level: str = "INFO"
    text: str = ""

    @property
    def log_text(self) -> str:
        return self.text or f"{self.kind.replace('_', ' ')}: {self.detail}"

    def to_dict(self) -> dict[str, Any]:
        return {"type": "event", "kind": self.kind, "time": self.time, "detail": self.detail,
                **self.fields}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Event:
        """A journalled event, replayed: its log line carries the time it happened."""
        fields = {k: v for k, v in d.items() if k not in ("type", "kind", "time", "detail")}
        return cls(str(d.get("kind")), str(d.get("detail", "")), fields, str(d.get("time", "")),
                   text=f"{d.get('time', '')} {d.get('kind')}: {d.get('detail', '')}")


@dataclass(frozen=True)
class StepStarted:
    step: Step
    eta_s: float  # wall seconds left in the plan, this step included


@dataclass(frozen=True)
class Stage:
    """What the step is doing now, for a progress display (not journalled)."""

    step: Step
    name: str  # "heat", "settle", "capture", "cool", "wait for 1A to cool", ...
    eta_s: float


@dataclass(frozen=True, eq=False)
class CapturedFrame:
    """A kept frame of step ``index``: its tracking, and one JPEG per camera."""

    index: int
    record: FrameRecord
    jpegs: Mapping[str, bytes]  # camera name -> JPEG


@dataclass(frozen=True, eq=False)
class Measurement:
    """Step ``record.index`` measured; ``backbone_mm`` (P, 3) is the PCC backbone fitted to its
    median markers (None when a segment could not be fitted)."""

    record: StepRecord
    backbone_mm: np.ndarray | None = None


@dataclass(frozen=True)
class StepEnded:
    step: Step
    record: StepRecord
    eta_s: float = math.nan  # wall seconds left in the plan after this step


Document = Plan | Event | StepStarted | Stage | CapturedFrame | Measurement | StepEnded


class Subscriber(Protocol):
    """Consumes documents; ``close`` when the run ends (flush, footer, release files)."""

    def __call__(self, doc: Document) -> None: ...

    def close(self) -> None: ...


class FunctionSubscriber:
    """A plain function as a subscriber (nothing to close)."""

    def __init__(self, fn: Callable[[Document], None]) -> None:
        self.fn = fn

    def __call__(self, doc: Document) -> None:
        self.fn(doc)

    def close(self) -> None:
        pass


class Dispatcher:
    """Delivers documents: to ``critical`` first (its failure propagates), then to ``others``
    (a failure is logged and forgotten); a step's :class:`CapturedFrame` documents reach the others only
    together with its :class:`Measurement`, once the critical subscriber has committed it."""

    def __init__(self, critical: Subscriber | None, others: Sequence[Subscriber] = ()) -> None:
        self.critical = critical
        self.others = list(others)
        self.failures: list[tuple[str, BaseException]] = []
        self._held: list[CapturedFrame] = []

    def subscribe(self, subscriber: Subscriber) -> None:
        self.others.append(subscriber)

    def __call__(self, doc: Document) -> None:
        if self.critical is not None:
            self.critical(doc)
        if isinstance(doc, CapturedFrame):
            self._held.append(doc)
            return
        held, self._held = self._held, []
        for d in (*held, doc):
            for sub in self.others:
                self._deliver(sub, d)

    def replay(self, doc: Document) -> None:
        """``doc`` (read back from the journal) to the other subscribers only: the critical
        one has it already."""
        for sub in self.others:
            self._deliver(sub, doc)

    def _deliver(self, sub: Subscriber, doc: Document) -> None:
        try:
            sub(doc)
        except Exception as exc:  # an output that can be rebuilt must not stop the campaign
            name = type(sub).__name__
            self.failures.append((name, exc))
            log.warning("%s failed on %s: %s: %s (the journal has it; the output is rebuilt on "
                        "resume)", name, type(doc).__name__, type(exc).__name__, exc)

    def close(self) -> None:
        """Close every subscriber, the critical one last; errors on the way out are dropped
        so that they never mask the one that stopped the run."""
        for sub in [*self.others, *([self.critical] if self.critical is not None else [])]:
            with contextlib.suppress(Exception):
                sub.close()
