"""The ``wildlift`` command: a thin click layer, one service call per command.

Errors of the WildLIFT and store families become one line on stderr and exit 1.

Commands are listed by name and summary (`LazyCommand`) and imported when used, so
`wildlift --help` starts without the numeric stack, DuckDB or viser, and a command
imports only what it needs.
"""

from __future__ import annotations

import importlib
import importlib.abc
import sys

import click

from wildlift import __version__
from wildlift.errors import USER_ERRORS

CONTEXT_SETTINGS = {"help_option_names": ["-h", "--help"], "max_content_width": 100}


_plugins_loaded = False


def load_plugins() -> None:
    """Add the commands other packages (the exporters) declare under the
    ``wildlift.commands`` entry point; wildlift itself never imports them. Loaded on first
    use, not at import: a plug-in module imports `wildlift.cli`, so loading it here at import
    time would be circular."""
    global _plugins_loaded
    if _plugins_loaded:
        return
    _plugins_loaded = True
    from importlib.metadata import entry_points  # 20 ms: only for a command not our own

    for entry in entry_points(group="wildlift.commands"):
        main.add_command(entry.load(), entry.name)


class LazyCommand(click.Command):
    """A command known by its name and summary until it is used.

    ``target`` is ``"module:attribute"`` of the real command and ``summary`` the first
    sentence of its help, which the listing shows; tests/wildlift/test_cli_lazy.py checks
    that the two agree.
    """

    def __init__(self, name: str, target: str, summary: str) -> None:
        super().__init__(name, help=summary)
        self.target = target

    def load(self) -> click.Command:
        module, _, attribute = self.target.partition(":")
        command = getattr(importlib.import_module(module), attribute)
        if not isinstance(command, click.Command):
            raise TypeError(f"{self.target} is not a click command")
        return command


class WildliftGroup(click.Group):
    """A group that maps WildLIFT and store errors to one clear line, lists the plug-in
    commands with its own, and imports a `LazyCommand` only when it is used."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        load_plugins()
        return super().list_commands(ctx)

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name not in COMMANDS:
            load_plugins()
        command = super().get_command(ctx, name)
        if isinstance(command, LazyCommand):
            command = command.load()
            self.add_command(command, name)
        return command

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        # click's own listing asks `get_command` for each command, which would import them
        # all; the summaries are enough.
        rows = [(name, self.commands[name]) for name in self.list_commands(ctx)
                if not self.commands[name].hidden]
        if rows:
            limit = formatter.width - 6 - max(len(name) for name, _ in rows)
            with formatter.section("Commands"):
                formatter.write_dl([(name, command.get_short_help_str(limit))
                                    for name, command in rows])

    def add_command(self, cmd: click.Command, name: str | None = None) -> None:
        _settle(cmd)
        super().add_command(cmd, name)

    def invoke(self, ctx: click.Context) -> object:
        try:
            return super().invoke(ctx)
        except USER_ERRORS as error:
            raise click.ClickException(str(error)) from None


class _NoPandas(importlib.abc.MetaPathFinder):
    """Finds pandas absent."""

    def find_spec(self, name: str, path: object, target: object = None) -> None:
        if name == "pandas" or name.startswith("pandas."):
            raise ModuleNotFoundError("pandas is kept out of this command", name=name)


def without_pandas() -> None:
    """Keep pandas out of this process: pyarrow imports it the first time Python values meet
    Arrow (a third of a second, more than the rest of a CLI edit's work), and no edit
    command uses it; pyarrow then works as if pandas were not installed. For the commands
    of one process only, never for a library caller."""
    if "pandas" not in sys.modules and not any(isinstance(f, _NoPandas) for f in sys.meta_path):
        sys.meta_path.insert(0, _NoPandas())


def _settle(command: click.Command) -> None:
    """Give a command (and a group's own) the CLI's help options and width, so that its
    help reads the same run under ``wildlift`` or on its own: click builds a command's help
    option once, from the first context that asks."""
    command.context_settings = {**CONTEXT_SETTINGS, **command.context_settings}
    if isinstance(command, click.Group):
        for sub in command.commands.values():
            _settle(sub)


@click.group(cls=WildliftGroup, context_settings=CONTEXT_SETTINGS)
@click.version_option(__version__, prog_name="wildlift")
def main() -> None:
    """WildLIFT: lift drone wildlife video to 3D tracks, boxes and viewpoint coverage.

    Every pipeline output and every human edit is an event in a store (a folder);
    views, exports and queries are built from it.

    Example:

    \b
        wildlift store init --store ./survey && wildlift query --store ./survey "SELECT 1"
    """


COMMANDS: dict[str, tuple[str, str]] = {
    "store": ("wildlift.cli.store_commands:store",
              "The event store: create, append, read, check and export it."),
    "query": ("wildlift.cli.store_commands:query",
              "Run one read-only SQL statement over the log and the views."),
    "sim": ("wildlift.cli.sim_commands:sim",
            "Render a synthetic drone flight over wildlife into OUT_DIR (new or empty)."),
    "telemetry": ("wildlift.cli.telemetry_commands:telemetry",
                  "Drone telemetry: DJI SRT sidecars of every known family and AirData "
                  "flight logs."),
    "ingest": ("wildlift.cli.rt_commands:ingest",
               "Register VIDEO: its hash, frame rate, size and frames; sample frames and "
               "match the telemetry to them by timestamp (never by frame counter)."),
    "reconstruct": ("wildlift.cli.rt_commands:reconstruct",
                    "Reconstruct VIDEO_ID: per frame a camera pose, intrinsics and a depth "
                    "map (stored as artifacts, from which the pointmap follows)."),
    "segment": ("wildlift.cli.rt_commands:segment",
                "Segment VIDEO_ID: instance masks (COCO RLE) with class, box and score per "
                "frame."),
    "track": ("wildlift.cli.rt_commands:track",
              "Lift every mask of VIDEO_ID to a 3D cluster and track the clusters (Kalman "
              "filter, Hungarian assignment, dormant pool for re-identification)."),
    "fit": ("wildlift.cli.annotate_commands:fit",
            "Fit an oriented 3D box to every track of VIDEO_ID from all of its frames: the "
            "vertical from the gimbal telemetry when there is some, one size per track, the "
            "centre behind the visible surface, the yaw chosen over the whole track, the "
            "heading from the track's motion, and a confidence per box (boxes.confidence)."),
    "stitch": ("wildlift.cli.annotate_commands:stitch",
               "Link the fitted tracks of VIDEO_ID across gaps (one animal hidden, out of "
               "view or missed for a while): each link merges the later track into the "
               "earlier, with the evidence in the history (`wildlift history`); `wildlift "
               "edit undo` on the kept track takes out the links this made into it."),
    "edit": ("wildlift.cli.annotate_commands:edit",
             "Refine boxes: every edit is an event on the track's stream."),
    "import": ("wildlift.cli.interchange_commands:import_group",
               "Import tracks made in other tools and compare them with ours."),
    "history": ("wildlift.cli.annotate_commands:history",
                "Print every event that touched a box: who, when, before and after (JSON "
                "lines)."),
    "viewpoints": ("wildlift.cli.viewpoint_commands:viewpoints",
                   "Score which faces of every animal the flight saw, how well and how "
                   "occluded; fill the face_visibility, coverage, face_summary, exemplars, "
                   "frame_viewpoints and viewpoint_suggestions views from the current boxes "
                   "and face labels."),
    "annotate": ("wildlift.cli.app_commands:annotate",
                 "Serve the box tool for VIDEO_ID in the browser: the frame's point cloud, "
                 "every box with its provenance, a gizmo on the selected box, keyframes, face "
                 "labels, snapping, review, merge and split, undo and notes."),
    "run": ("wildlift.cli.run_commands:run",
            "Run VIDEO through every stage: ingest, reconstruct, segment, track, fit, stitch "
            "and viewpoints."),
    "batch": ("wildlift.cli.batch_commands:batch",
              "Run every video of MANIFEST (CSV with a header) through every stage into the "
              "store, several at once."),
    "eval": ("wildlift.cli.eval_commands:eval_command",
             "Score a video's tracks, boxes and viewpoints against the simulated flight it "
             "came from: TrackEval's CLEAR, Identity, HOTA and Count, geometric acceptance "
             "and heading flips, per-face visibility accuracy, F1 and ROC AUC, occlusion "
             "error."),
    "eval-suite": ("wildlift.cli.eval_commands:eval_suite",
                   "Run the simulator suite (scenarios x seeds) through every stage, score it "
                   "with the baselines and the simulated annotator, and write the paper's "
                   "Figure 2 tables, ours beside the paper's, into EVALUATION.md."),
}
"""WildLIFT's own commands: ``{name: (target, summary)}`` (see `LazyCommand`)."""

for _name, (_target, _summary) in COMMANDS.items():
    main.add_command(LazyCommand(_name, _target, _summary))
