"""The views users query: projections of the event log into DuckDB tables."""

from store import Projector
from wildlift.views.annotate import AnnotateProjector as AnnotateProjector
from wildlift.views.interchange import InterchangeProjector as InterchangeProjector
from wildlift.views.notes import NotesProjector as NotesProjector
from wildlift.views.rt import RtProjector as RtProjector
from wildlift.views.viewpoint import ViewpointProjector as ViewpointProjector


def projectors() -> list[Projector]:
    """Every WildLIFT projection, in the order they are brought up to date."""
    return [NotesProjector(), RtProjector(), AnnotateProjector(), ViewpointProjector(),
            InterchangeProjector()]
