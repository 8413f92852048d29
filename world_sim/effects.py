"""Effects a pure node core hands its node to carry out, shared by every node core."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class LogLine:
    level: str                        # "info" | "warning" | "error"
    text: str

    def emit(self, logger) -> None:
        # One call site per severity: rclpy refuses a second severity from the same line.
        if self.level == "error":
            logger.error(self.text)
        elif self.level == "warning":
            logger.warning(self.text)
        else:
            logger.info(self.text)
