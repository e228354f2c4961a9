"""A Newsvendor whose worker process kills itself (SIGKILL) in one chosen cell while a marker
file exists: the test domain for 'a killed worker loses only its cell'."""

import os
import signal
from dataclasses import dataclass
from pathlib import Path

from newsvendor import Newsvendor, NewsvendorConfig


@dataclass(frozen=True)
class KillableConfig(NewsvendorConfig):
    kill_marker: str = ""
    kill_alpha: float = 0.2
    kill_set: str = "box"


class KillableNewsvendor(Newsvendor):
    name = "killable_newsvendor"
    Config = KillableConfig

    def extra_metrics(self, set_kind, model, splits, alpha, task):
        c = self.config
        marker = Path(c.kill_marker) if c.kill_marker else None
        if marker is not None and marker.exists() and set_kind == c.kill_set and alpha == c.kill_alpha:
            marker.unlink()
            os.kill(os.getpid(), signal.SIGKILL)  # mid-cell: trained, not yet reported
        return {}
