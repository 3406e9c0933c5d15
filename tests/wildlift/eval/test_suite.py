"""The write-up: which goals a summary meets, and only the generated part rewritten."""

from __future__ import annotations

import pytest

from wildlift.errors import InputError
from wildlift.eval import suite


def _summary(ours_idf1=0.99, best_idf1=0.97, recall=1.0, ids=51, acceptance=0.95,
             flips=0.02, accuracies=(0.96, 0.97), acceptance_recon=None):
    track = {"IDF1": ours_idf1, "Recall": recall, "IDs": ids, "GT_IDs": 50}
    return {
        "tracking": {"detections": {"all": {
            "wildlift": track, "wildlift:normalised": {"IDF1": 1.0},  # ours, not a baseline
            "bytetrack:default": {"IDF1": best_idf1}, "nn-3d": {"IDF1": best_idf1 - 0.1}}}},
        "boxes": {"all": {"acceptance": acceptance, "flip_rate": flips,
                          "acceptance_recon": acceptance_recon}},
        "effort": {"all": {"keyframe_ratio": 0.1}},
        "viewpoints": {"zebra": {"accuracy": accuracies[0]},
                       "rhino": {"accuracy": accuracies[1]},
                       "all": {"accuracy": 0.5}, "occlusion": {}},
    }


def test_goals_met_and_not():
    assert all(ok for _, _, ok in suite.goals(_summary()))
    failing = suite.goals(_summary(ours_idf1=0.985, best_idf1=0.99, recall=0.999, ids=53,
                                   acceptance=0.9, flips=0.05, accuracies=(0.96, 0.94)))
    assert [ok for _, _, ok in failing] == [False] * 6
    measured = dict((goal, text) for goal, text, _ in failing)
    assert "ByteTrack (defaults) 0.990" in measured[
        "overall IDF1 >= 0.98 and above every baseline"]
    assert measured["predicted identities within 5 % of the truth"] == "53 for 50 (6 % off)"
    assert measured["viewpoint accuracy >= 0.95 for every species"] == "rhino 0.940, zebra 0.960"


def test_write_evaluation_keeps_what_is_around_the_markers(tmp_path):
    path = tmp_path / "EVALUATION.md"
    suite.write_evaluation(path, f"{suite.BEGIN}\none\n{suite.END}")
    assert path.read_text() == f"# Evaluation\n\n{suite.BEGIN}\none\n{suite.END}\n"
    path.write_text(f"# E\n\nBefore.\n\n{suite.BEGIN}\none\n{suite.END}\n\nAfter.\n")
    suite.write_evaluation(path, f"{suite.BEGIN}\ntwo\n{suite.END}")
    assert path.read_text() == f"# E\n\nBefore.\n\n{suite.BEGIN}\ntwo\n{suite.END}\n\nAfter.\n"
    assert not list(tmp_path.glob("*.tmp"))


def test_the_reconstruction_acceptance_is_a_goal_of_its_own():
    goals = {goal: (text, ok) for goal, text, ok in suite.goals(_summary(
        acceptance=0.4, acceptance_recon=0.95))}
    assert goals["geometric acceptance >= 93 % against the truth"] == ("40.0 %", False)
    assert goals["geometric acceptance >= 93 % against the reconstruction (the paper's "
                 "sense)"] == ("95.0 %", True)
    assert len(suite.goals(_summary())) == 6  # no reconstruction figure, no goal


def test_any_seed_makes_suite_entries():
    entries = suite.suite_entries(["rhino-solo", "mixed"], [31, 7], frames=20)
    assert entries == [("rhino-solo", 31, 20), ("rhino-solo", 7, 20), ("mixed", 31, 20),
                       ("mixed", 7, 20)]
    every = suite.suite_entries([], [41])
    assert len(every) == 6 and all(seed == 41 and n == 200 for _, seed, n in every)
    with pytest.raises(InputError, match="unknown scenario nosuch; the suite has"):
        suite.suite_entries(["nosuch"], [0])
    with pytest.raises(InputError, match="no seeds given"):
        suite.suite_entries([], [])


def test_runs_under_each_preset_sit_side_by_side():
    realistic = _summary(acceptance=0.1, acceptance_recon=0.6)
    harsh = _summary(acceptance=0.3)
    table = suite.headline_table([(realistic, [{"reconstruction": "realistic"}] * 2),
                                  (harsh, [{}])])
    rows = table.splitlines()[2:]
    assert rows[0].startswith("| realistic | 2 | 0.990 | 51 / 50 | 10.0 % | 60.0 % |")
    # Raw results from before the presets were made under the harsh settings.
    assert rows[1].startswith("| harsh | 1 | 0.990 | 51 / 50 | 30.0 % | n/a |")
    assert suite.preset_of([{"reconstruction": "clean"}, {}]) == "mixed"
