"""The dashboard's Stop: a fixed control of its own on the page, outside viser's client.

viser's GUI runs in a React app that also renders the 3-D scene; on a busy browser (software WebGL, a cloud
streaming) its controls answer seconds late, and a panel whose lines change height moves its buttons under
the cursor. Stop must not depend on either. So the page the dashboard serves carries one more element: a
red STOP button fixed to the bottom-left corner of the window (a strip across the top on a phone held
upright; it never moves within a layout), which posts
`POST /api/robot/stop` itself on the pointer going down (not on the release), and the keys Esc and Space
(Space outside text fields) do the same. It goes to the API, not through viser's websocket, so a frame or a
twin update queued on the websocket cannot delay it. Stop is refused to a viewer by the API as everywhere;
for a viewer the button is shown disabled.

The web Stop is not a safety function: the cell's emergency stop is. The button says so.

`stop_control_html(role)` returns the snippet `app.web` inserts before `</body>` of viser's page (inline
style and script: the page's content security policy allows inline scripts).
"""

from __future__ import annotations

from app.auth import Role, allowed

_STYLE = (
    "position:fixed;z-index:2147483647;font:14px sans-serif;"
    "background:rgba(255,255,255,0.92);border:1px solid #b00;border-radius:8px;padding:6px 8px;"
    "box-shadow:0 1px 4px rgba(0,0,0,.3);box-sizing:content-box"
)
# Where it sits: the bottom-left corner, or on a narrow portrait screen (a phone upright, where viser's
# panel is a sheet over the bottom of the page) a strip across the top, with viser's notifications moved
# below it (they sit top left, where their close buttons would be under the strip). Each layout has its one
# place.
_PLACE = (
    "#s2g-stop{left:12px;bottom:12px;width:214px}"
    "@media (max-width:600px) and (orientation:portrait){#s2g-stop{left:8px;right:8px;top:8px;"
    "bottom:auto;width:auto}.mantine-Notifications-root{margin-top:84px}}"
)
_BUTTON = (
    "display:block;width:100%;min-height:44px;font:bold 18px sans-serif;color:#fff;background:#d00;"
    "border:0;border-radius:6px;cursor:pointer;touch-action:manipulation"
)

_SCRIPT = """
(function () {
  var box = document.getElementById("s2g-stop");
  var button = document.getElementById("s2g-stop-button");
  var said = document.getElementById("s2g-stop-said");
  if (button.disabled) { return; }
  function stop(how) {
    said.textContent = "stopping (" + how + ")...";
    fetch("/api/robot/stop", {method: "POST", credentials: "same-origin", keepalive: true})
      .then(function (r) { return r.json().then(function (b) {
        said.textContent = r.ok ? "stop sent: " + (b.message || "stopped")
                                : "refused: " + (b.detail || r.status);
      }); })
      .catch(function (e) { said.textContent = "stop NOT sent: " + e; });
  }
  button.addEventListener("pointerdown", function (e) { e.preventDefault(); stop("button"); });
  button.addEventListener("keydown", function (e) { if (e.key === "Enter") { stop("Enter"); } });
  document.addEventListener("keydown", function (e) {
    var t = e.target;
    var typing = t && (t.tagName === "INPUT" || t.tagName === "TEXTAREA" || t.isContentEditable);
    if (e.key === "Escape" || ((e.key === " " || e.code === "Space") && !typing)) {
      e.preventDefault(); e.stopPropagation(); stop(e.key === "Escape" ? "Esc" : "Space");
    }
  }, true);
  box.setAttribute("data-ready", "1");
})();
"""


def stop_control_html(role: Role) -> str:
    """The Stop control for a user of `role` (disabled for a viewer)."""
    can = allowed(role, "operator")
    hint = "Esc or Space" if can else "a viewer cannot stop the arm"
    return (
        f"<style>{_PLACE}</style>"
        f'<div id="s2g-stop" style="{_STYLE}" role="region" aria-label="Stop">'
        f'<button id="s2g-stop-button" type="button" style="{_BUTTON}"{"" if can else " disabled"}'
        f' title="Stop any motion now ({hint})">STOP</button>'
        f'<div style="font-size:11px;margin-top:3px">{hint}. Not a safety stop: use the cell\'s emergency '
        "stop.</div>"
        '<div id="s2g-stop-said" style="font-size:11px;height:14px;overflow:hidden;white-space:nowrap;'
        'text-overflow:ellipsis" aria-live="polite"></div></div>'
        f"<script>{_SCRIPT}</script>"
    )


def with_stop_control(page: str, role: Role) -> str:
    """viser's client page with the Stop control inserted before `</body>`."""
    return page.replace("</body>", stop_control_html(role) + "</body>", 1)
