"""The VO room study's config (sims.vo_experiment.VoStudyConfig): checked when made, and what a sweep records
and resumes with."""
from __future__ import annotations

import pytest

from sims.cores import CORE
from sims.vo_experiment import ExperimentError, VoStudyConfig, run_vo_study, saved_study_settings


def test_variants_are_parsed_in_order_without_repeats_and_the_room_is_copied():
    room = {"camera_direction": "inward"}
    cfg = VoStudyConfig(variants="fej,STANDARD,fej", room=room)
    room["wall_offset_m"] = 3.0
    assert cfg.variants == ("fej", "standard") and cfg.room == {"camera_direction": "inward"}
    assert VoStudyConfig().variants == ("fej", "standard", "batch")


@pytest.mark.parametrize("kw, needle", [
    ({"camera": "fisheye"}, "camera must be 'mono' or 'stereo', got 'fisheye'"),
    ({"window": 1}, "window must be >= 2 poses, got 1"),
    ({"room": {"wall_offset": 3.0}}, "invalid VO room setting: .*wall_offset"),
    ({"duration_s": float("nan")}, "invalid VO room setting: .*duration_s"),
    ({"batch_backend": "ceres"}, "batch_backend must be one of .*'ceres'"),
    ({"fixed_definition": "frozen"}, "unknown FIXED definition 'frozen'"),
    ({"landmark_exit": "never"}, "unknown landmark exit 'never'"),
    ({"variants": "fej,nope"}, "nope"),
    ({"variants": ""}, "no variant given"),
])
def test_a_setting_out_of_range_is_refused_by_name(kw, needle):
    with pytest.raises(ExperimentError, match=needle):
        VoStudyConfig(**kw)


def test_sweep_params_hold_the_options_only_when_not_the_default():
    assert VoStudyConfig(duration_s=5, variants="fej").sweep_params() == {
        "camera": "stereo", "duration_s": 5.0, "variants": ["fej"], "window": 40, "batch_backend": "lm", "core": CORE}
    p = VoStudyConfig(room={"wall_offset_m": 3.0}, fixed_definition="removed", landmark_exit="track-end").sweep_params()
    assert (p["room"], p["fixed_definition"], p["landmark_exit"]) == ({"wall_offset_m": 3.0}, "removed", "track-end")


def test_a_saved_sweep_gives_back_its_config(tmp_path):
    cfg = VoStudyConfig(camera="stereo", duration_s=0.6, variants="fej,fixed", window=5, batch_backend="smoother",
                        room={"camera_direction": "inward"}, fixed_definition="blanket-prior")
    run_vo_study(cfg, runs=1, seed=3, out_dir=tmp_path / "vo", workers=1, progress=False)
    saved = saved_study_settings(tmp_path / "vo")
    assert (saved["runs"], saved["seed"]) == (1, 3)
    assert VoStudyConfig(**{k: saved[k] for k in VoStudyConfig.__dataclass_fields__}) == cfg
