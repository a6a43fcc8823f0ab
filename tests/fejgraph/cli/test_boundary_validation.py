"""Absurd numbers are refused at the boundary (command line and the study functions), before
anything runs; duplicated list entries are refused."""
import math

import pytest

from fejgraph.cli.main import main

TINY_VO = ["vo", "--runs", "1", "--duration", "1", "--variants", "fej", "--workers", "1", "--no-progress"]
TINY_VINS = ["vins", "--runs", "1", "--duration", "1", "--policies", "keep", "--fej", "on", "--clones", "1",
             "--references", "none", "--no-progress"]


def _refused(argv, capsys, needle, tmp_path) -> None:
    out = tmp_path / "never-written"
    try:
        code = main([*argv, "--out", str(out)])
    except SystemExit as e:  # argparse's own checks
        code = e.code
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err and needle in err, err
    assert not out.exists()


@pytest.mark.parametrize("option, value, needle", [
    ("--duration", "inf", "duration"), ("--duration", "nan", "duration"), ("--duration", "1e9", "duration"),
    ("--duration", "-1", "duration"), ("--runs", "1000000", "runs"), ("--workers", "100000", "workers"),
    ("--wall-offset", "inf", "wall-offset"), ("--window", "1", "window"),
])
def test_vo_refuses_absurd_numbers(option, value, needle, tmp_path, capsys):
    _refused([*TINY_VO, option, value], capsys, needle, tmp_path)


@pytest.mark.parametrize("option, value, needle", [
    ("--duration", "inf", "duration"), ("--duration", "nan", "duration"), ("--duration", "1e9", "duration"),
    ("--noise-px", "nan", "noise"), ("--noise-px", "inf", "noise"), ("--noise-px", "1e6", "noise"),
    ("--noise-px", "0", "noise"), ("--runs", "1000000", "runs"), ("--workers", "100000", "workers"),
    ("--lm-lambda-initial", "inf", "lm-lambda-initial"), ("--clones", "0", "clones"),
    ("--clones", "1,1", "1"), ("--noise-px", "1,1.0", "1"), ("--policies", "keep,KEEP", "keep"),
    ("--fej", "on,on", "on"), ("--references", "batch,batch", "batch"),
])
def test_vins_refuses_absurd_numbers_and_duplicates(option, value, needle, tmp_path, capsys):
    _refused([*TINY_VINS, option, value], capsys, needle, tmp_path)


@pytest.mark.parametrize("option, value", [("--min-disparity", "nan"), ("--min-disparity", "-1"),
                                           ("--chi2-level", "2"), ("--chi2-level", "nan"), ("--chi2-level", "0")])
def test_kitti_refuses_absurd_gates(option, value, tmp_path, capsys):
    _refused(["kitti", "--variants", "fej", "--max-pose", "5", option, value], capsys, option.lstrip("-").split("-")[0],
             tmp_path)


@pytest.mark.parametrize("value", ["inf", "nan", "0"])
def test_euroc_refuses_absurd_durations(value, tmp_path, capsys):
    _refused(["euroc", "--variants", "eqvio", "--duration", value], capsys, "duration", tmp_path)


@pytest.mark.parametrize("kw, needle", [({"duration_s": math.nan}, "duration_s .*nan"),
                                        ({"duration_s": math.inf}, "duration_s .*inf"),
                                        ({"duration_s": 1e9}, "duration_s .*1000000000"),
                                        ({"runs": 10**6}, "runs .*1000000"), ({"workers": 10**5}, "workers .*100000")])
def test_the_vo_study_function_refuses_them_too(kw, needle, tmp_path):
    from sims.vo_experiment import ExperimentError, VoStudyConfig, run_vo_study

    study = {k: kw.pop(k) for k in list(kw) if k in VoStudyConfig.__dataclass_fields__}
    with pytest.raises(ExperimentError, match=needle):
        run_vo_study(VoStudyConfig(**{"duration_s": 1.0, "variants": "fej", **study}),
                     **{"runs": 1, "out_dir": tmp_path / "x", "workers": 1, **kw})
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("kw, needle", [
    ({"clones": (1, 1)}, "clones lists 1 more than once"), ({"noise_px": (1.0, 1.0)}, "noise_px lists 1.0 more than once"),
    ({"noise_px": (math.nan,)}, r"noise_px .*\(nan,\)"), ({"policies": ("keep", "KEEP")}, "policies lists 'keep' more than once"),
    ({"fej": (True, True)}, "fej lists True more than once"), ({"duration_s": math.inf}, "duration .*inf"),
    ({"references": ("batch", "batch")}, "references lists 'batch' more than once"), ({"window": 0}, "window 0"),
])
def test_the_vins_config_refuses_them_too(kw, needle):
    from sims.vins_experiment import ExperimentError, VinsStudyConfig

    with pytest.raises(ExperimentError, match=needle):
        VinsStudyConfig(**kw)


def test_a_sweep_refuses_absurd_run_and_worker_counts(tmp_path):
    from sims.montecarlo import SweepError, run_sweep

    from tests.helpers.montecarlo import toy_task

    for kw in ({"n_runs": 10**6, "workers": 1}, {"n_runs": 1, "workers": 10**5}, {"n_runs": 0, "workers": 1}):
        with pytest.raises(SweepError):
            run_sweep(toy_task, tmp_path / "x", variants=["consistent"], seed=0, progress=False, **kw)
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("cls, field, value", [
    ("sims.vo_room:VoRoomConfig", "duration_s", math.nan), ("sims.vo_room:VoRoomConfig", "duration_s", 1e9),
    ("sims.vo_room:VoRoomConfig", "wall_offset_m", math.inf), ("sims.vo_room:VoRoomConfig", "sigma_px", -1.0),
    ("sims.vo_room:VoRoomConfig", "room_m", (24.0, math.nan, 5.0)),
    ("sims.vins:VinsSimConfig", "noise_px", math.nan), ("sims.vins:VinsSimConfig", "noise_px", -1.0),
    ("sims.vins:VinsSimConfig", "duration_s", math.inf), ("sims.vins:VinsSimConfig", "gravity", math.nan),
    ("realdata.kitti_frontend:KittiFrontEndParams", "chi2_level", 1.0),
    ("realdata.kitti_frontend:KittiFrontEndParams", "min_disparity_px", math.nan),
])
def test_the_simulator_and_front_end_configs_refuse_them(cls, field, value):
    import importlib

    from fejgraph.errors import ConfigError

    module, name = cls.split(":")
    with pytest.raises(ConfigError, match=field):
        getattr(importlib.import_module(module), name)(**{field: value})


def test_name_lists_parse_one_way_and_each_caller_raises_its_error(capsys):
    """``fejgraph.validation.parse_names``: lower-cased, blanks skipped, first occurrence kept; the KITTI
    command (exit 2), the GNSS variants and the EuRoC names refuse an unknown or empty list alike."""
    from fejgraph.errors import ConfigError
    from fejgraph.validation import parse_names
    from realdata.euroc_run import VariantNotAvailable, parse_names as euroc_names
    from realdata.gnss_kitti import check_variants

    assert parse_names(" B,a,,b ,A", ("a", "b"), "letter") == ["b", "a"]
    assert parse_names(["a"], ("a",), "letter") == ["a"]
    for bad, needle in (("a,c", "unknown letter 'c'; choose from a, b"), (" , ", "no letter given")):
        with pytest.raises(ConfigError, match=needle):
            parse_names(bad, ("a", "b"), "letter")
        with pytest.raises(VariantNotAvailable, match=needle):
            euroc_names(bad, ("a", "b"), "letter")
    with pytest.raises(ConfigError, match="unknown variant 'nope'"):
        check_variants(["fej", "nope"])
    for arg, needle in (("fej,nope", "unknown variant 'nope'; choose from fej,"), (",", "no variant given")):
        assert main(["kitti", "--variants", arg]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and needle in err, err
