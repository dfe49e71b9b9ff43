"""Progress events of a run, shown by the CLI and streamed by the API."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field


@dataclass
class Event:
    """One thing that happened in a run.

    Attributes
    ----------
    kind : ``step`` | ``pose`` | ``detection`` | ``residuals`` | ``log`` | ``result`` | ``error``.
    message : operator-readable text.
    data : structured details, e.g. ``{"step": "capture", "pose": 3, "n_poses": 14}``.
    t_s : unix time [s].
    """

    kind: str
    message: str
    data: dict = field(default_factory=dict)
    t_s: float = field(default_factory=time.time)

    def to_dict(self) -> dict:
        return {"kind": self.kind, "message": self.message, "data": self.data, "t_s": self.t_s}


EventSink = Callable[[Event], None]


def ignore_events(_: Event) -> None:
    """An event sink that drops everything."""
