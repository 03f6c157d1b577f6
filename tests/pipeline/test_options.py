import argparse
import subprocess
import sys
from typing import get_args

import pytest

from stn_stab.catalogue import DEFAULT_KEYFRAME_INTERVAL, FILTERS, LAG_MOTIONS, SYSTEMS, system_spec
from stn_stab.pipeline.errors import StabilizeError
from stn_stab.pipeline.options import FilterChoice, LagMotion, MethodName, StabilizeOptions


class TestCatalogue:
    def test_literals_are_the_catalogue(self):
        assert get_args(MethodName) == tuple(SYSTEMS)
        assert get_args(FilterChoice) == (*FILTERS, "auto")
        assert get_args(LagMotion) == tuple(LAG_MOTIONS)

    def test_the_estimators_keyframe_default_is_the_catalogues(self):
        from stn_stab.motion import estimator

        assert estimator.DEFAULT_KEYFRAME_INTERVAL == DEFAULT_KEYFRAME_INTERVAL

    def test_specs(self):
        assert system_spec("homography-ma-dual").dual and system_spec("homography-ma-dual").clamp_scale
        assert system_spec("translation-filter").has_filter and not system_spec("translation-filter").full_frame
        assert system_spec("similarity-filter").model == "similarity" and system_spec("similarity-filter").full_frame
        with pytest.raises(ValueError, match="unknown method 'nope'"):
            system_spec("nope")


class TestStabilizeOptions:
    def test_defaults_are_the_command_lines(self):
        from stn_stab.cli.stabilize import add_arguments, options_from_args

        parser = argparse.ArgumentParser()
        add_arguments(parser)
        from_cli = options_from_args(parser.parse_args(["in.mp4", "-o", "out.mp4"]))
        assert from_cli == StabilizeOptions(progress=True)  # the command line shows its bars unless --quiet

    def test_make(self):
        options = StabilizeOptions.make(method="translation-filter", crop=0.2)
        assert options.method == "translation-filter" and options.crop == 0.2 and options.crf == 18
        assert StabilizeOptions.make(options, crf=20).method == "translation-filter"
        with pytest.raises(TypeError, match="unknown option"):
            StabilizeOptions.make(speed=3)
        with pytest.raises(TypeError, match="must be a StabilizeOptions"):
            StabilizeOptions.make({"crop": 0.1})

    @pytest.mark.parametrize("changes, message", [
        ({"crop": 0.95}, "--crop must be in [0, 0.9)"),
        ({"crop": float("nan")}, "--crop must be in [0, 0.9)"),
        ({"batch_size": 0}, "--batch-size must be >= 1"),
        ({"method": "nope"}, "--method nope: choose one of"),
        ({"filter_name": "median"}, "--filter median"),
        ({"filter_name": "auto", "method": "similarity-filter"}, "--filter auto works with"),
        ({"full_frame": "yes"}, "--full-frame yes"),
        ({"transforms": "t.txt"}, "expected one of .json, .csv"),
        ({"level": -1.0}, "--level must be a positive number"),
    ])
    def test_invalid(self, changes, message):
        with pytest.raises(StabilizeError, match=message.replace("[", r"\[").replace(")", r"\)")):
            StabilizeOptions.make(**changes).validate()

    def test_valid_defaults(self):
        StabilizeOptions().validate()
        assert StabilizeOptions().resolved_full_frame() is True  # the default is a warp system
        assert StabilizeOptions(method="translation-filter").resolved_full_frame() is False
        assert StabilizeOptions(method="translation-filter", full_frame="on").resolved_full_frame() is True

    def test_torch_free(self):
        code = ("import sys, stn_stab, stn_stab.pipeline, stn_stab.pipeline.options, stn_stab.catalogue; "
                "stn_stab.pipeline.options.StabilizeOptions().validate(); sys.exit('torch' in sys.modules)")
        assert subprocess.run([sys.executable, "-c", code], timeout=120).returncode == 0
