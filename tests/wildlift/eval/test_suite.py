"""The write-up: which goals a summary meets, and only the generated part rewritten."""

from __future__ import annotations

from wildlift.eval import suite


def _summary(ours_idf1=0.99, best_idf1=0.97, recall=1.0, ids=51, acceptance=0.95,
             flips=0.02, accuracies=(0.96, 0.97)):
    track = {"IDF1": ours_idf1, "Recall": recall, "IDs": ids, "GT_IDs": 50}
    return {
        "tracking": {"detections": {"all": {
            "wildlift": track, "wildlift:normalised": {"IDF1": 1.0},  # ours, not a baseline
            "bytetrack:default": {"IDF1": best_idf1}, "nn-3d": {"IDF1": best_idf1 - 0.1}}}},
        "boxes": {"all": {"acceptance": acceptance, "flip_rate": flips}},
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
