"""A tiny dataset (made by the dataset module's own writer) and one evaluation of it, shared by the tests.

Two procedural clips (pans), 10 frames of 96x72 before the border-free crop; the evaluation runs
one of our systems in-process (no Python start-up per run) and the FFmpeg peers when the ffmpeg has them.
"""

import os

import pytest

from stn_stab.data.dataset import make_dataset
from stn_stab.evaluation.runner import EvaluationSettings, evaluate_dataset

NUM_CLIPS, NUM_FRAMES, SIZE = 2, 10, (96, 72)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> str:
    folder = os.path.join(str(tmp_path_factory.mktemp("evaluation")), "dataset")
    make_dataset(folder, procedural=NUM_CLIPS, procedural_frames=NUM_FRAMES, procedural_size=SIZE, seed=3)
    return folder


@pytest.fixture(scope="session")
def evaluation(tiny_dataset, tmp_path_factory):
    """``(results, report folder, printed notes)`` of one in-process run: translation-filter + peers."""
    out = os.path.join(str(tmp_path_factory.mktemp("evaluation")), "report")
    notes = []
    settings = EvaluationSettings(dataset=tiny_dataset, out=out, methods=["translation-filter"], peers=True,
                                  in_process=True, quiet=True, command="python -m stn_stab evaluate (test)")
    results = evaluate_dataset(settings, on_message=notes.append)
    return results, out, notes
