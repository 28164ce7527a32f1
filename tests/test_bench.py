"""sparsepose-bench and the progress rows: schema, plots, and failing baselines."""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import pytest
from PIL import Image

from conftest import fern_plane_prior
from sparsepose_method.eval import bench
from sparsepose_method.eval.progress import PROGRESS_COLUMNS, log_spaced_steps

pytestmark = pytest.mark.slow

TINY_MODEL = {
    "log2_hashmap_size": 12,
    "num_levels": 8,
    "max_res": 256,
    "num_proposal_samples_per_ray": (32, 16),
    "num_nerf_samples_per_ray": 16,
}


def test_log_spaced_steps():
    assert log_spaced_steps(1000, 4) == [0, 9, 99, 999]
    assert log_spaced_steps(10, 20) == list(range(10))
    assert log_spaced_steps(0, 5) == [] and log_spaced_steps(100, 0) == []
    assert log_spaced_steps(7, 1) == [6]


def test_benchmark_rows_plots_and_a_failing_baseline(fern_dir: Path, tmp_path: Path, monkeypatch):
    prior = fern_plane_prior(fern_dir, tmp_path / "prior")

    def broken():
        raise RuntimeError("this baseline cannot start")

    monkeypatch.setitem(bench.METHODS, "broken-baseline", broken)
    settings = bench.BenchSettings(
        data=fern_dir, out=tmp_path / "bench", train_views=("3",), depth_prior=str(prior), max_image_side=32,
        iterations=8, rays_per_batch=128, eval_points=2, model_overrides=TINY_MODEL,
    )
    result = bench.run_benchmark(settings, ["sparsepose", "broken-baseline", "depth-nerfacto"], command="pytest")
    finals = {f["method"]: f for f in result["finals"]}
    assert finals["sparsepose"]["status"] == "ok" and finals["depth-nerfacto"]["status"] == "ok"
    assert finals["broken-baseline"]["status"].startswith("failed: RuntimeError: this baseline cannot start")

    with open(result["paths"]["progress"]) as handle:
        rows = list(csv.DictReader(handle))
    assert tuple(rows[0].keys()) == PROGRESS_COLUMNS
    for method in ("sparsepose", "depth-nerfacto"):
        mine = [r for r in rows if r["method"] == method]
        assert [int(r["step"]) for r in mine] == [0, 7]
        times = [float(r["train_seconds"]) for r in mine]
        assert times == sorted(times) and times[0] > 0
        assert all(float(r["psnr"]) > 0 for r in mine) and all(r["ssim"] for r in mine)
        assert all(r["depth_abs_rel_vs_prior"] for r in mine)
    # L_M is on in the second half (the plan kept it: there is a depth prior); depth-nerfacto has its own term.
    assert [bool(r["confidence_depth_loss"]) for r in rows if r["method"] == "sparsepose"] == [False, True]
    assert all(r["depth_loss"] for r in rows if r["method"] == "depth-nerfacto")

    for key in ("psnr_plot", "ssim_plot"):
        with Image.open(result["paths"][key]) as image:
            assert image.format == "PNG" and image.size[0] > 300
    summary = Path(result["paths"]["summary"]).read_text()
    assert "broken-baseline | failed" in summary and "Machine:" in summary and "Command: `pytest`" in summary


def test_report_tables_from_benchmark_outputs(tmp_path: Path):
    """The paper-style tables are filled from the final.json files, failures and provenance included."""
    import json

    from sparsepose_method.eval.report import build_report

    def bench_dir(scene, finals):
        folder = tmp_path / scene
        folder.mkdir()
        (folder / "final.json").write_text(json.dumps({"command": "sparsepose-bench x", "machine": "cpu", "date": "2026-12-12", "finals": finals}))
        return folder

    ok = lambda m, p, s: {"method": m, "status": "ok", "psnr": p, "ssim": s, "lpips": None, "train_seconds": 10.0, "iterations": 5}  # noqa: E731
    fern = bench_dir("fern", [ok("sparsepose", 20.0, 0.6), ok("nerfacto", 15.0, 0.4)])
    dtu = bench_dir("dtu", [ok("sparsepose", 18.0, 0.7), {"method": "nerfacto", "status": "failed: RuntimeError: x"}])
    poses = tmp_path / "poses.csv"
    poses.write_text("# command: python benchmarks/frontend_poses.py\n"  # provenance lines as frontend_poses.py writes them
                     "scene,method,registered,rra@5,rta@5\nfern,ours_classical,3/3,100%,100%\n")
    report = build_report([fern, dtu], poses, fern)
    assert "| sparsepose | 20.00 | 0.600 | n/a | 18.00 | 0.700 | n/a | 19.00 | 0.650 | – |" in report
    assert "| nerfacto | 15.00 | 0.400 | n/a | failed | failed | failed | – | – | – |" in report
    assert "| nerfacto | 15.00 | -5.00 | 0.400 |" in report  # ablation row with its difference to the full model
    assert "| fern | ours_classical | 3/3 | 100% | 100% |" in report
    assert "Command: `sparsepose-bench x`" in report and "Machine: cpu" in report and "Date: 2026-12-12" in report


def test_a_tables_time_ratios_divide_by_the_first_run_of_the_same_command(tmp_path: Path):
    """A scene folder gathering several commands' runs never divides one command's time by another's."""
    ok = lambda m, seconds, command: {"method": m, "status": "ok", "train_seconds": seconds, "command": command}  # noqa: E731
    finals = [ok("a", 100.0, "first"), ok("b", 150.0, "first"), ok("c", 300.0, "second"), ok("d", 600.0, "second"),
              {"method": "e", "status": "failed: RuntimeError: x", "command": "second"}]
    settings = bench.BenchSettings(data=tmp_path, out=tmp_path)
    bench.write_outputs(settings, finals, command="first; second")
    assert [f.get("time_ratio_vs_first") for f in finals] == [1.0, 1.5, 1.0, 2.0, None]
    rows = list(csv.DictReader((tmp_path / "final.csv").read_text().splitlines()))
    assert [r["time_ratio_vs_first"] for r in rows] == ["1", "1.5", "1", "2", ""]


def test_report_ablation_from_a_seed_study(tmp_path: Path):
    """benchmarks/seeds.py's JSON: each variant's mean over the seeds that ran, failures left out."""
    import json

    from sparsepose_method.eval.report import build_report

    def row(seed, method, psnr, status="ok"):
        return {"scene": "fern", "seed": seed, "method": method, "status": status, "psnr": psnr, "ssim": 0.5,
                "lpips": None, "train_seconds": 100.0 + seed, "iterations": 600}

    rows = [row(0, "sparsepose", 20.0), row(1, "sparsepose", 21.0), row(0, "sparsepose-no-lm", 19.0),
            row(1, "sparsepose-no-lm", None, status="failed: x"), row(0, "nerfacto", 15.0),
            {**row(0, "sparsepose", 9.0), "scene": "dtu"}]
    study = tmp_path / "ablation_fern.json"
    study.write_text(json.dumps(rows))
    (tmp_path / "ablation_fern.md").write_text("# x\n\nCommand: `python benchmarks/seeds.py --scenes fern`\nMachine: cpu\n")
    report = build_report(ablation=study)
    assert "| sparsepose | 20.50 | +0.00 | 0.500 | – | 100 | 600 | ok |" in report
    assert "| sparsepose-no-lm | 19.00 | -1.50 |" in report and "| nerfacto | 15.00 | -5.50 |" in report
    assert "1 or 2 per variant" in report and "Command: `python benchmarks/seeds.py --scenes fern`" in report


def test_a_remedy_is_kept_only_when_better_on_every_seed_of_two_scenes(tmp_path: Path):
    """Issue 14 item 5's rule from a seeds.py JSON: better on a scene = higher on every paired seed (>= 2)."""
    import json

    from sparsepose_method.eval.report import remedy_table, remedy_verdicts

    def row(scene, seed, method, psnr, status="ok"):
        return {"scene": scene, "seed": seed, "method": method, "status": status, "psnr": psnr, "ssim": 0.5,
                "train_seconds": 100.0, "iterations": 600}

    base = {"fern": (20.0, 21.0, 20.5), "dtu": (9.0, 9.5, 9.2), "lego": (14.0, 14.0, 14.0)}
    rows = []
    for scene, values in base.items():
        for seed, value in enumerate(values):
            rows.append(row(scene, seed, "sparsepose", value))
    # "a": higher on every seed of fern and dtu, lower on lego -> kept; "b": one lower seed on dtu -> fern only.
    rows += [row("fern", s, "a", base["fern"][s] + 0.3) for s in range(3)]
    rows += [row("dtu", s, "a", base["dtu"][s] + 0.1) for s in range(3)]
    rows += [row("lego", s, "a", 13.0) for s in range(3)]
    rows += [row("fern", s, "b", base["fern"][s] + 1.0) for s in range(3)]
    rows += [row("dtu", 0, "b", 9.5), row("dtu", 1, "b", 9.4), row("dtu", 2, "b", 9.9)]
    # A failed seed is left out of the pairs: lego has one paired seed, never enough to be better.
    rows += [row("lego", 0, "b", 15.0), row("lego", 1, "b", None, status="failed: x")]
    # "c" ran one seed, lower: not better already (better needs every seed higher).
    rows += [row("lego", 0, "c", 13.5)]
    verdicts = {v["method"]: v for v in remedy_verdicts(rows)}
    assert verdicts["a"]["better_on"] == ["fern", "dtu"] and verdicts["a"]["kept"]
    assert verdicts["a"]["scenes"]["fern"]["delta"] == pytest.approx(0.3)
    assert verdicts["b"]["better_on"] == ["fern"] and not verdicts["b"]["kept"]
    assert verdicts["b"]["scenes"]["dtu"]["wins"] == 2 and verdicts["b"]["scenes"]["lego"]["seeds"] == 1
    study = tmp_path / "study.json"
    study.write_text(json.dumps(rows))
    (tmp_path / "study.md").write_text("# x\n\nCommand: `python benchmarks/seeds.py --scenes fern`\nMachine: cpu\n")
    text = remedy_table(study)
    assert "| a | fern | 3 | 20.50 | 20.80 | +0.30 | 3/3 | better |" in text
    assert "| b | dtu | 3 | 9.23 | 9.60 | +0.37 | 2/3 | not better |" in text
    assert "| b | lego | 1 | 14.00 | 15.00 | +1.00 | 1/1 | one seed: too few |" in text
    assert "| c | lego | 1 | 14.00 | 13.50 | -0.50 | 0/1 | not better |" in text
    assert "**not kept**" in text and "**kept**" in text and "Command: `python benchmarks/seeds.py --scenes fern`" in text


def test_a_seed_repeats_a_run_and_another_seed_changes_it(fern_dir: Path, tmp_path: Path):
    prior = fern_plane_prior(fern_dir, tmp_path / "prior")

    def final_psnr(seed: int, name: str) -> float:
        settings = bench.BenchSettings(
            data=fern_dir, out=tmp_path / name, train_views=("3",), depth_prior=str(prior), max_image_side=32,
            iterations=6, rays_per_batch=128, eval_points=1, model_overrides=TINY_MODEL, seed=seed,
        )
        (final,) = bench.run_benchmark(settings, ["sparsepose"], command="pytest")["finals"]
        assert final["status"] == "ok"
        return final["psnr"]

    first = final_psnr(0, "a")
    assert final_psnr(0, "b") == first
    assert final_psnr(1, "c") != first


@pytest.mark.serial  # compares training time with its budget
def test_a_time_budget_sets_every_methods_iterations_from_its_step_time(fern_dir: Path, tmp_path: Path):
    """sparsepose through its pipeline option, the baseline through the same budget class: each trains
    the T measured for it, its last evaluation is at T - 1 and the time spent is about the budget."""
    prior = fern_plane_prior(fern_dir, tmp_path / "prior")
    settings = bench.BenchSettings(
        data=fern_dir, out=tmp_path / "bench", train_views=("3",), depth_prior=str(prior), max_image_side=32,
        iterations=10**6, seconds=20.0, rays_per_batch=128, eval_points=3, model_overrides=TINY_MODEL,
    )
    result = bench.run_benchmark(settings, ["sparsepose", "depth-nerfacto"], command="pytest")
    with open(result["paths"]["progress"]) as handle:
        rows = list(csv.DictReader(handle))
    for final in result["finals"]:
        assert final["status"] == "ok", final
        iterations, step_time = final["iterations"], final["seconds_per_step_measured"]
        assert 8 < iterations < 10**6 and step_time > 0
        assert final["train_seconds"] == pytest.approx(20.0, rel=0.25)
        last = [int(r["step"]) for r in rows if r["method"] == final["method"]][-1]
        assert last == iterations - 1


def test_goals_compare_full_evaluations_else_the_same_sampled_pixels():
    """The equal-time goal uses full-image PSNR where both runs have it, else PSNR on the same sampled
    held-out pixels (said in the cell), else "not run"."""
    from sparsepose_method.eval.report import goals_table

    def run(label, psnr=None, sampled=None):
        return {"method": label, "status": "ok", "psnr": psnr, "psnr_sampled": sampled, "sampled_pixels": 8192}

    posefree = [
        {"scene": "fern", "finals": [run("sparsepose 5 min", 17.0, 16.5), run("nerfacto 5 min", 13.5, 13.9)]},
        {"scene": "horns", "finals": [run("sparsepose 5 min", 15.2, 15.0), run("nerfacto 5 min", None, 11.0),
                                      run("depth-nerfacto 5 min", None, None)]},
    ]
    table = goals_table(posefree)
    assert "| sparsepose 5 min minus nerfacto 5 min, pose-free | fern | +3.50 dB | ≥ 3 dB | met |" in table
    assert ("| sparsepose 5 min minus nerfacto 5 min, pose-free | horns | +4.00 dB (on 8192 sampled held-out pixels) "
            "| ≥ 3 dB | met |") in table
    assert "| sparsepose 5 min minus depth-nerfacto 5 min, pose-free | horns | not run | ≥ 1.5 dB | not run |" in table
    assert "| PSNR, pose-free, 20 min | fern | not run |" in table


def test_sampled_psnr_table_includes_runs_evaluated_on_sampled_pixels_only():
    from sparsepose_method.eval.report import sampled_psnr_table

    runs = [{"scene": "horns", "finals": [{"method": "sparsepose 5 min", "status": "ok", "psnr": 15.2, "psnr_sampled": 15.01},
                                           {"method": "nerfacto 5 min", "status": "ok", "psnr_sampled": 11.5}]},
            {"scene": "lego", "finals": [{"method": "nerfacto 5 min", "status": "failed: x"}]}]
    table = sampled_psnr_table(runs, ["sparsepose 5 min", "nerfacto 5 min"], ["horns", "lego", "temple"])
    assert "| sparsepose 5 min | 15.01 | not run | not run |" in table
    assert "| nerfacto 5 min | 11.50 | failed | not run |" in table


def test_phone_capture_rows_mark_sampled_psnr_and_compare_with_the_ground_truth_row():
    """Issue 28's rows: full-image PSNR, else the sampled-pixel PSNR marked; the goals use the ground-truth
    row for the pose-free gap and the sampled pixels for nerfacto when it has no full evaluation."""
    from sparsepose_method.eval.report import phone_goals_table, phone_methods, phone_table

    def run(label, psnr=None, sampled=None, **extra):
        return {"method": label, "status": "ok", "psnr": psnr, "psnr_sampled": sampled, "sampled_pixels": 8192,
                "iterations": 500, **extra}

    gt = [{"scene": "fox", "finals": [run("sparsepose 5 min", 20.5, 20.0), run("nerfacto 5 min", None, 16.0),
                                      run("sparsepose-contracted 5 min", 21.0, 20.5)]}]
    posefree = [{"scene": "fox", "finals": [run("sparsepose 5 min", 18.5, 18.0, psnr_refined=19.5)]}]
    methods = phone_methods(gt)
    assert methods[-1] == "sparsepose-contracted 5 min"
    table = phone_table(gt, methods, ("fox", "wooden_bird"))
    assert "| fox | sparsepose 5 min | 20.50 | – | 20.00 | 500 |" in table
    assert "| fox | nerfacto 5 min | 16.00ˢ | – | 16.00 | 500 |" in table
    assert "| wooden_bird | sparsepose 20 min | not run | not run | not run | not run |" in table
    assert "| fox | sparsepose 20 min | not run |" in table and "| wooden_bird | sparsepose-contracted" not in table
    assert "| fox | sparsepose 5 min | 18.50 | – | 18.00 | 19.50 | 500 |" in phone_table(posefree, methods, ("fox",), refined=True)
    goals = phone_goals_table(gt, posefree, ("fox", "beer_can"))
    assert "| PSNR, ground-truth cameras, 5 min | fox | 20.50 dB | ≥ 20 dB | met |" in goals
    assert ("| sparsepose minus nerfacto, ground-truth cameras, 5 min | fox | +4.00 dB (on 8192 sampled held-out "
            "pixels) | ≥ 3 dB | met |") in goals
    assert "| pose-free (as trained) minus ground-truth cameras, 5 min | fox | -2.00 dB | ≥ -1.5 dB | missed by 0.50 dB |" in goals
    assert "| pose-free (after test-time pose refinement) minus ground-truth cameras, 5 min | fox | -1.00 dB | ≥ -1.5 dB | met |" in goals
    assert "| PSNR, ground-truth cameras, 5 min | beer_can | not run |" in goals


def test_depth_error_against_a_prior_larger_than_the_training_images():
    """The prior at the photos' size and the cameras downscaled (the phone captures: 960 px prior, 480 px
    training): the prior's pixels are read at the camera's pixels scaled to the map, so a model that
    renders the prior exactly has no error (before, the prior's pixel indices were used as camera pixels)."""
    import numpy as np
    import torch
    from nerfstudio.cameras.cameras import Cameras

    from sparsepose_method.eval.progress import depth_error_against_prior

    height, width = 12, 8
    cameras = Cameras(camera_to_worlds=torch.eye(4)[None, :3], fx=10.0, fy=10.0, cx=width / 2, cy=height / 2,
                      width=width, height=height)
    rows = (np.arange(2 * height, dtype=np.float32) + 0.5) / (2 * height)
    prior = np.repeat((1.0 + rows)[:, None], 2 * width, axis=1)  # z-depth 1 + row / height, at twice the size

    class PriorModel:
        """Renders z = 1 + v / height at the camera pixel row v its ray goes through."""
        device = torch.device("cpu")

        def __call__(self, bundle):
            d = bundle.directions
            v = height / 2 + 10.0 * d[:, 1] / d[:, 2]  # OpenGL camera: pixel rows go down -y, it looks along -z
            z = 1.0 + v / height
            norms = bundle.metadata.get("directions_norm") if bundle.metadata else None
            return {"expected_depth": z[:, None] * (norms if norms is not None else 1.0)}

    error = depth_error_against_prior(PriorModel(), cameras, [prior], num_rays=256)
    assert error is not None and error < 1e-4


def test_the_pose_free_front_end_options_reach_every_methods_dataparser(fern_dir: Path, tmp_path: Path):
    """nvs.py's --known-focal and --features: the focal (held) and the features go to the front end of
    sparsepose and of the baselines alike; left unset, the front end self-calibrates with SIFT."""
    given = bench.BenchSettings(data=fern_dir / "images_8", out=tmp_path, scene_format="images", test_poses_from=fern_dir,
                                frontend_focal=407.5, frontend_features="aliked")
    for method in ("sparsepose", "nerfacto"):
        parser = bench.configure(method, given).pipeline.datamanager.dataparser
        assert (parser.focal, parser.fix_focal, parser.features) == (407.5, True, "aliked")
        settings = parser.setup()._frontend_settings()
        assert (settings.sfm.focal, settings.sfm.fix_focal, settings.features) == (407.5, True, "aliked")
    default = bench.configure("sparsepose", bench.BenchSettings(data=fern_dir, out=tmp_path)).pipeline.datamanager.dataparser
    assert (default.focal, default.fix_focal, default.features) == (None, False, "sift")


def test_the_pose_free_exif_focal_can_be_held(fern_dir: Path, tmp_path: Path):
    """nvs.py's --fix-exif-focal: the front end holds the photos' EXIF focal (``--fix-focal`` alone, as
    before issue 37) instead of taking it as a prior; a given focal wins over it."""
    held = bench.BenchSettings(data=fern_dir / "images_8", out=tmp_path, scene_format="images", test_poses_from=fern_dir,
                               frontend_fix_focal=True)
    parser = bench.configure("sparsepose", held).pipeline.datamanager.dataparser
    assert (parser.focal, parser.fix_focal) == (None, True)
    assert parser.setup()._frontend_settings().exif_focal == "fix"
    both = dataclasses.replace(held, frontend_focal=407.5)
    parser = bench.configure("sparsepose", both).pipeline.datamanager.dataparser
    assert (parser.focal, parser.fix_focal) == (407.5, True)
    assert parser.setup()._frontend_settings().exif_focal != "fix"
