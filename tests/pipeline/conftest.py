import os

import pytest
import torch


@pytest.fixture(scope="session")
def clips(tmp_path_factory):
    """Three 8-frame 96x64 H.264 clips with a known shake, in one folder: ``(folder, [paths])``."""
    import stn_stab
    from stn_stab.data.procedural import render_scene_video
    from stn_stab.data.synthetic_video import make_unsteady_video

    folder = tmp_path_factory.mktemp("clips")
    paths = []
    for seed, name in enumerate(("a.mp4", "b.mov", "c.mkv")):
        gen = torch.Generator().manual_seed(seed)
        pair = make_unsteady_video(render_scene_video(8, 64, 96, gen), gen, crop_ratio=0.0)
        path = os.path.join(str(folder), name)
        stn_stab.write_video(path, pair.unstable, fps=25.0)
        paths.append(path)
    return str(folder), paths
