"""The category vocabulary of a live cell and teaching by example.

The vocabulary (names, CLIP prompts, place locations) is the cell configuration's `vocabulary.categories`,
replaced whole by `SetVocabulary`; the classifier follows (`set_vocabulary`, with renames so that what it
learned about a category follows its new name). `Teach` gives the classifier one object of the current
frame as an example of a category.

Thread: the handlers run on the controller thread; `vocabulary_json` may be called from any thread (the
list is replaced in one assignment by the controller thread only).
"""

from __future__ import annotations

from typing import Any

from app.control.commands import Invalid, Reply, SetVocabulary, Teach
from core.config import CellConfig
from core.frame import Frame
from pipeline.classify import Classifier
from pipeline.ranking import Ranking


class Vocabulary:
    """The vocabulary and the teaching handlers (see the module docstring)."""

    def __init__(self, cfg: CellConfig, classifier: Classifier | None) -> None:
        self.cfg = cfg
        self.classifier = classifier

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.cfg.vocabulary.categories]

    def vocabulary_json(self) -> dict[str, Any]:
        """The vocabulary document (`GET /api/vocabulary`)."""
        return {
            "categories": [
                {"name": c.name, "prompts": list(c.prompts), "place": list(c.place)}
                for c in list(self.cfg.vocabulary.categories)
            ]
        }

    def set_vocabulary(self, cmd: SetVocabulary) -> Reply:
        cats = list(cmd.categories)
        if self.classifier is not None:
            if cmd.renames:
                self.classifier.set_vocabulary(cats, renames=cmd.renames)
            else:
                self.classifier.set_vocabulary(cats)
        self.cfg.vocabulary.categories[:] = cats  # in place: the classifier and the planner hold this list
        return Reply(200, f"{len(cats)} categories", self.vocabulary_json())

    def teach(self, cmd: Teach, frame: Frame | None, ranking: Ranking | None, frame_id: int) -> Reply:
        if self.classifier is None:
            raise Invalid("this classifier backend cannot be taught", 409)
        if cmd.category not in self.names:
            raise Invalid(f"unknown category {cmd.category!r}; known: {', '.join(self.names)}")
        if cmd.frame_id is not None and cmd.frame_id != frame_id:
            raise Invalid(
                f"object {cmd.object_id} was clicked in frame {cmd.frame_id}, the scene is now frame "
                f"{frame_id}: click the object again",
                409,
            )
        o = ranking.result.object(cmd.object_id) if ranking is not None else None
        if o is None or frame is None:
            raise Invalid(f"no object {cmd.object_id} in frame {frame_id}", 404)
        self.classifier.teach(frame, o.mask, frame.points_world(), cmd.category)
        return Reply(200, f"object {cmd.object_id} of frame {frame_id} taught as {cmd.category}")
