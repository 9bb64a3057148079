"""The dashboard's viser side: the shared status and scene (`app.gui.dashboard`) and each browser's controls
(`app.gui.panel`), built from one small piece per tab (`pick`, `tune`, `vocabulary`, `record`).
"""

from app.gui.dashboard import Dashboard
from app.gui.panel import Panel

__all__ = ["Dashboard", "Panel"]
