"""The Vocabulary tab (integrator): the category list, editing a category, teaching a clicked object.

The clicked object belongs to the frame it was clicked in: when a new frame arrives it is forgotten (and
the tab says so), and `Teach` names the frame, so the controller refuses to teach another frame's object.

Threads: callbacks and `clicked` run on viser's thread pool; `sync` on the controller thread.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from app.control import commands as cmds
from app.drawing import md

if TYPE_CHECKING:
    from app.control.controller import Snapshot
    from app.gui.panel import Panel

NEW = "(new)"
DEFAULT_PLACE = (0.0, -0.45, 0.15)


class VocabularyTab:
    """The Vocabulary tab's controls (see the module docstring)."""

    def __init__(self, panel: Panel, gui: Any) -> None:
        self.panel = panel
        dis = not panel.can(cmds.SetVocabulary)
        self.clicked_object: tuple[int, int] | None = None
        """(object id, frame id) of the last click, or None."""
        self.vocab_md = gui.add_markdown("")
        self.clicked_md = gui.add_markdown("Clicked object: none (click one in the scene to teach it).")
        self.category = gui.add_dropdown("Category", (NEW,), initial_value=NEW, disabled=dis)
        self.cat_name = gui.add_text("Name", initial_value="", disabled=dis)
        self.cat_prompts = gui.add_text("Prompts (; separated)", initial_value="", disabled=dis)
        self.cat_place = gui.add_vector3("Place (m)", DEFAULT_PLACE, step=0.01, disabled=dis)
        self.cat_save = gui.add_button("Save category", disabled=dis)
        self.cat_remove = gui.add_button("Remove category", disabled=dis)
        self.teach = gui.add_button("Teach clicked object as category", disabled=dis)
        self.reclassify = gui.add_button("Re-classify now", disabled=dis)
        on = panel.on
        on(self.category, self._category_selected)
        on(self.cat_save, self._category_save)
        on(self.cat_remove, self._category_remove)
        on(self.teach, self._teach)
        on(self.reclassify, lambda: panel.act(cmds.Reclassify()))

    def _vocab(self) -> list[dict[str, Any]]:
        return self.panel.controller.vocabulary.vocabulary_json()["categories"]

    # viser pool

    def clicked(self, oid: int, snap: Snapshot) -> None:
        assert snap.ranking is not None
        self.clicked_object = (oid, snap.frame_id)
        o = snap.ranking.object(oid)
        if o is not None:
            self.clicked_md.content = (
                f"Clicked object: **{oid}** ({md(o.label)} {o.label_confidence:.2f}, frame {snap.frame_id})"
            )

    def _category_selected(self) -> None:
        sel = self.category.value
        if sel == NEW:  # a new category starts empty, not with the last one's prompts and place
            self.cat_name.value = ""
            self.cat_prompts.value = ""
            self.cat_place.value = DEFAULT_PLACE
            return
        for c in self._vocab():
            if c["name"] == sel:
                self.cat_name.value = c["name"]
                self.cat_prompts.value = "; ".join(c["prompts"])
                self.cat_place.value = tuple(c["place"])

    def _category_save(self) -> None:
        cats = self._vocab()
        entry = {
            "name": str(self.cat_name.value).strip(),
            "prompts": [p.strip() for p in str(self.cat_prompts.value).split(";") if p.strip()],
            "place": list(self.cat_place.value),
        }
        sel = self.category.value
        idx = next((i for i, c in enumerate(cats) if c["name"] == sel), None)
        renames = None
        if idx is None:
            cats.append(entry)
        else:
            cats[idx] = entry  # edit in place; a new name renames (its taught examples follow)
            if entry["name"] != sel:
                renames = {sel: entry["name"]}
        if self.panel.act(lambda: cmds.SetVocabulary(cats, renames)).ok:
            self._select_category(entry["name"])  # the saved one stays selected: a second save edits it

    def _category_remove(self) -> None:
        if self.category.value == NEW:
            self.panel.refuse("remove", "choose a category to remove first")
            return
        cats = [c for c in self._vocab() if c["name"] != self.category.value]
        if self.panel.act(lambda: cmds.SetVocabulary(cats)).ok:
            self._select_category(NEW)

    def _select_category(self, name: str) -> None:
        """Select `name` in the Category dropdown and show its fields ("(new)": empty fields)."""
        if name not in self.category.options:
            self.category.options = (*self.category.options, name)
        self.category.value = name
        if name == NEW:
            self.cat_name.value = ""
            self.cat_prompts.value = ""
            self.cat_place.value = DEFAULT_PLACE
        else:
            self._category_selected()

    def _teach(self) -> None:
        if self.clicked_object is None:
            self.panel.refuse("teach", "click an object in the scene first")
            return
        if self.category.value == NEW:
            self.panel.refuse("teach", "choose the category to teach in the Category dropdown first")
            return
        oid, frame_id = self.clicked_object
        self.panel.act(lambda: cmds.Teach(oid, self.category.value, frame_id))

    # controller thread

    def sync(self, snap: Snapshot) -> None:
        if self.clicked_object is not None and self.clicked_object[1] != snap.frame_id:
            oid, old = self.clicked_object
            self.clicked_object = None
            self.clicked_md.content = (
                f"Clicked object: none (object {oid} was in frame {old}; the scene is now frame "
                f"{snap.frame_id}: click again)"
            )
        vocab = self._vocab()
        names = tuple(c["name"] for c in vocab)
        if tuple(self.category.options) != (NEW,) + names:
            self.category.options = (NEW,) + names
        self.vocab_md.content = "  \n".join(
            f"**{md(c['name'])}** -> place {tuple(round(x, 2) for x in c['place'])}; "
            f"prompts: {md(', '.join(c['prompts'])) or '-'}"
            for c in vocab
        )
