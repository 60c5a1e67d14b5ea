"""agents.evaluation.plots: the frames of a chunk make a GIF."""

import numpy as np

from agents.evaluation import Chunk, run_chunk
from agents.evaluation.plots import save_gif
from baselines import PDExpert


def test_frames_of_a_small_chunk_make_a_gif(tmp_path):
    (record,) = run_chunk(Chunk("paper", {"scenario": "paper_open", "noise": "none"}, "PD", 0, 1), PDExpert, frames=True)
    frames = record.trace.frames
    assert len(frames) == len(record.trace.states) and frames[0].shape == (480, 640, 3) and frames[0].dtype == np.uint8
    path = save_gif(tmp_path / "flight.gif", frames[::5], fps=10)
    assert path.stat().st_size > 1000
