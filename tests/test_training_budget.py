"""Time budgets: the arithmetic, the trainer glue (fake clock), the CPU defaults, one tiny real run."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
import torch
from nerfstudio.engine.schedulers import ExponentialDecaySchedulerConfig

from sparsepose_method import training_budget
from sparsepose_method.eval.progress import read_progress
from sparsepose_method.model.schedules import low_frequency_phase
from sparsepose_method.training_budget import (
    MEASURE_FROM_STEP,
    MEASURE_STEPS,
    TrainingTimeBudget,
    iterations_for_budget,
    resolve_budget,
    schedule_length,
)

MEASURED = MEASURE_FROM_STEP + MEASURE_STEPS


# ------------------------------------------------------------------------------------ resolve_budget


def test_no_budget_is_a_fixed_count():
    choice = resolve_budget(None, 5000, None, 5000)
    assert choice.budget_s is None and choice.max_iterations == 5000


def test_cpu_defaults_give_the_budget_with_the_default_cap():
    choice = resolve_budget(540.0, 30_000, 540.0, 30_000)
    assert choice.budget_s == 540.0 and choice.max_iterations == 30_000
    assert "540 s" in choice.reason


def test_explicit_iterations_win_over_the_default_budget():
    choice = resolve_budget(540.0, 600, 540.0, 30_000)
    assert choice.budget_s is None and choice.max_iterations == 600
    assert "--max-num-iterations" in choice.reason


def test_explicit_budget_and_iterations_cap_the_budget():
    choice = resolve_budget(120.0, 600, 540.0, 30_000)
    assert choice.budget_s == 120.0 and choice.max_iterations == 600
    # A budget given where the machine has none (GPU defaults) is a budget too.
    assert resolve_budget(60.0, 5000, None, 5000).budget_s == 60.0


@pytest.mark.parametrize("bad", [0.0, -5.0, math.inf, math.nan])
def test_a_budget_must_be_positive_and_finite(bad):
    with pytest.raises(ValueError, match="time-budget-s"):
        resolve_budget(bad, 5000, None, 5000)


# ------------------------------------------------------------------------------------ arithmetic


def test_iterations_fill_the_remaining_budget():
    # 25 steps in 10 s, then 0.5 s per step: 290 s left -> 580 more steps.
    assert iterations_for_budget(300.0, 10.0, 25, 0.5, 100_000) == 605
    assert iterations_for_budget(300.0, 10.0, 25, 0.5, 400) == 400  # capped


def test_a_spent_budget_gives_one_more_step_never_fewer_than_done():
    assert iterations_for_budget(5.0, 9.0, 25, 0.5, 100_000) == 26
    assert iterations_for_budget(5.0, 9.0, 25, 0.5, 10) == 26


def test_step_time_must_be_positive():
    with pytest.raises(ValueError):
        iterations_for_budget(10.0, 0.0, 0, 0.0, 100)


# ------------------------------------------------------------------------------------ trainer glue


class _FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def _fake_trainer(clock, seconds_per_step, slow_first=0.0, later=None):
    """``later``: (from_step, seconds) - the steps get cheaper or dearer from that step on."""
    scheduler = ExponentialDecaySchedulerConfig(lr_final=1e-4, max_steps=30_000)
    model = SimpleNamespace(total=None, run=None)

    def set_total_steps(total, run_steps=None):
        model.total, model.run = total, run_steps

    model.set_total_steps = set_total_steps
    trainer = SimpleNamespace(
        _start_step=0,
        stop_training=False,
        config=SimpleNamespace(max_num_iterations=30_000),
        optimizers=SimpleNamespace(config={"fields": {"optimizer": None, "scheduler": scheduler}}),
        pipeline=SimpleNamespace(model=model),
    )

    def train_iteration(step):
        seconds = later[1] if later is not None and step >= later[0] else seconds_per_step
        clock.now += seconds + (slow_first if step < MEASURE_FROM_STEP else 0.0)
        return step

    trainer.train_iteration = train_iteration
    return trainer, scheduler, model


def _run(trainer, steps):
    for step in range(steps):
        if trainer.stop_training:
            return step
        trainer.train_iteration(step)
    return steps


def test_budget_sets_every_schedule_and_stops_at_t(monkeypatch):
    clock = _FakeClock()
    monkeypatch.setattr(training_budget.time, "perf_counter", clock)
    trainer, scheduler, model = _fake_trainer(clock, seconds_per_step=0.5, slow_first=1.0)
    seen = []
    budget = TrainingTimeBudget(trainer, budget_s=100.0, max_iterations=30_000)
    budget.listeners.append(seen.append)
    ran = _run(trainer, 30_000)
    # The first 5 steps took 1.5 s (not timed), then 0.5 s: whenever the window ends, 100 s - 7.5 s at
    # 0.5 s per step is 185 more steps after the first 5, T = 190.
    expected = MEASURED + int((100.0 - (MEASURE_FROM_STEP * 1.5 + MEASURE_STEPS * 0.5)) // 0.5)
    assert budget.seconds_per_step == pytest.approx(0.5)
    assert budget.total_steps == expected == 190
    assert seen == [expected] * 3 and model.total == expected  # both corrections agreed
    assert scheduler.max_steps == expected and trainer.config.max_num_iterations == expected
    assert ran == expected  # steps 0 .. T-1 trained, then the loop stops
    assert clock.now == pytest.approx(100.0, abs=0.5)


def test_the_console_progress_follows_t(monkeypatch):
    """nerfstudio's "% Done" and ETA divide by the iteration count the writer was set up with (the cap);
    once T is set they divide by T."""
    from nerfstudio.utils import writer

    monkeypatch.setitem(writer.GLOBAL_BUFFER, "max_iter", 30_000)
    clock = _FakeClock()
    monkeypatch.setattr(training_budget.time, "perf_counter", clock)
    trainer, _, _ = _fake_trainer(clock, seconds_per_step=0.5, slow_first=1.0)
    budget = TrainingTimeBudget(trainer, budget_s=100.0, max_iterations=30_000)
    _run(trainer, 30_000)
    assert writer.GLOBAL_BUFFER["max_iter"] == budget.total_steps == 190


def test_budget_is_corrected_once_when_the_steps_get_cheaper(monkeypatch):
    clock = _FakeClock()
    monkeypatch.setattr(training_budget.time, "perf_counter", clock)
    trainer, scheduler, model = _fake_trainer(clock, seconds_per_step=0.5, later=(MEASURED, 0.4))
    # (the window ends after 10 steps, at 5% of the budget; the pace changes at step 25)
    seen = []
    budget = TrainingTimeBudget(trainer, budget_s=100.0, max_iterations=30_000)
    budget.listeners.append(seen.append)
    ran = _run(trainer, 30_000)
    first = MEASURED + int((100.0 - MEASURED * 0.5) // 0.5)
    assert seen[0] == first and len(seen) == 3 and seen[1] > first
    assert ran == seen[-1] == budget.total_steps == model.total == scheduler.max_steps
    assert clock.now == pytest.approx(100.0, abs=0.5)  # uncorrected, the run would end at ~85 s


def test_slow_steps_do_not_spend_a_short_budget_on_measuring(monkeypatch):
    clock = _FakeClock()
    monkeypatch.setattr(training_budget.time, "perf_counter", clock)
    trainer, _, _ = _fake_trainer(clock, seconds_per_step=1.0)
    budget = TrainingTimeBudget(trainer, budget_s=40.0, max_iterations=30_000)
    ran = _run(trainer, 1000)
    # 5 untimed steps, then the window ends after 3 (3 s >= 5% of 40 s): T = 8 + (40 - 8) / 1 = 40.
    assert budget.total_steps == ran == 40 and clock.now == pytest.approx(40.0)


def test_slower_second_half_is_caught_by_the_late_correction(monkeypatch):
    clock = _FakeClock()
    monkeypatch.setattr(training_budget.time, "perf_counter", clock)
    trainer, _, _ = _fake_trainer(clock, seconds_per_step=0.5, later=(100, 0.6))
    budget = TrainingTimeBudget(trainer, budget_s=100.0, max_iterations=30_000)
    ran = _run(trainer, 30_000)
    assert ran == budget.total_steps
    assert clock.now == pytest.approx(100.0, rel=0.02)  # without the corrections: 107 s


def test_budget_respects_the_cap(monkeypatch):
    clock = _FakeClock()
    monkeypatch.setattr(training_budget.time, "perf_counter", clock)
    trainer, scheduler, _ = _fake_trainer(clock, seconds_per_step=0.01)
    budget = TrainingTimeBudget(trainer, budget_s=100.0, max_iterations=60)
    assert _run(trainer, 1000) == 60 and budget.total_steps == 60 and scheduler.max_steps == 60


def test_resumed_budget_keeps_its_t(monkeypatch):
    clock = _FakeClock()
    monkeypatch.setattr(training_budget.time, "perf_counter", clock)
    trainer, scheduler, model = _fake_trainer(clock, seconds_per_step=0.5)
    budget = TrainingTimeBudget(trainer, budget_s=1.0, max_iterations=30_000)
    budget.resume(120)
    assert model.total == 120 and scheduler.max_steps == 120
    assert _run(trainer, 1000) == 120 and budget.total_steps == 120  # no new measurement


def test_until_t_is_measured_the_schedules_hold_whatever_the_cap(monkeypatch):
    """A budget capped at 650 steps and an uncapped one train the same schedules from step 0: before,
    the capped one laid them over its cap for the measuring steps (its annealing opened, then closed
    again when T was set) and a capped study was not the run a budget trains."""
    from nerfstudio.engine.schedulers import ExponentialDecayScheduler

    seen = {}
    for cap in (650, 1_000_000):
        clock = _FakeClock()
        monkeypatch.setattr(training_budget.time, "perf_counter", clock)
        trainer, scheduler, model = _fake_trainer(clock, seconds_per_step=0.5)
        scheduler.max_steps = cap  # as nerfstudio's config and the benchmark's configure set it
        trainer.config.max_num_iterations = cap
        budget = TrainingTimeBudget(trainer, budget_s=300.0, max_iterations=cap, schedule_min_steps=1500)
        lr = ExponentialDecayScheduler(scheduler).get_scheduler(
            torch.optim.SGD([torch.zeros(1, requires_grad=True)], lr=1e-2), lr_init=1e-2)
        schedules = []
        for step in range(MEASURED + 5):
            schedules.append((model.total, scheduler.max_steps, lr.lr_lambdas[0](step)))
            trainer.train_iteration(step)
        seen[cap] = schedules
        assert budget.total_steps == 600 and trainer.config.max_num_iterations == 600  # both below the cap
    assert seen[650] == seen[1_000_000]
    held = [s for s in seen[650] if s[0] == training_budget.UNMEASURED_SCHEDULE_STEPS]
    assert len(held) == MEASURED  # steps 0 .. 24: learning rate at its start, nothing scheduled moves
    assert all(lr_factor == pytest.approx(1.0, abs=1e-6) for _, _, lr_factor in held)
    assert seen[650][-1][:2] == (1500, 1500)  # then the floor's schedules, in both


def test_schedule_length_is_the_stretched_run_or_the_floor_never_shorter_than_the_run():
    assert schedule_length(190) == 190
    assert schedule_length(190, stretch=4.0) == 760
    assert schedule_length(190, min_steps=1500) == 1500 and schedule_length(2000, min_steps=1500) == 2000
    assert schedule_length(400, stretch=4.0, min_steps=1500) == 1600
    with pytest.raises(ValueError, match="at least 1"):
        schedule_length(10, stretch=0.5)


def test_stretched_schedules_span_a_multiple_of_t_and_stop_at_t(monkeypatch):
    clock = _FakeClock()
    monkeypatch.setattr(training_budget.time, "perf_counter", clock)
    trainer, scheduler, model = _fake_trainer(clock, seconds_per_step=0.5, slow_first=1.0)
    lines = []
    budget = TrainingTimeBudget(trainer, budget_s=100.0, max_iterations=30_000, announce=lines.append,
                                schedule_stretch=4.0)
    ran = _run(trainer, 30_000)
    assert ran == budget.total_steps == trainer.config.max_num_iterations == model.run == 190  # as unstretched
    assert "190 iterations; the schedules span 760 (4x the iterations" in lines[0]
    assert scheduler.max_steps == model.total == budget.schedule_steps == 760
    budget.resume(120)
    assert model.total == scheduler.max_steps == 480 and budget.total_steps == model.run == 120
    with pytest.raises(ValueError, match="at least 1"):
        TrainingTimeBudget(trainer, budget_s=1.0, max_iterations=10, schedule_stretch=0.5)


def test_a_budget_of_few_steps_trains_the_first_part_of_the_floors_schedules(monkeypatch):
    clock = _FakeClock()
    monkeypatch.setattr(training_budget.time, "perf_counter", clock)
    trainer, scheduler, model = _fake_trainer(clock, seconds_per_step=0.5, slow_first=1.0)
    lines = []
    budget = TrainingTimeBudget(trainer, budget_s=100.0, max_iterations=30_000, announce=lines.append,
                                schedule_min_steps=1500)
    assert _run(trainer, 30_000) == budget.total_steps == model.run == 190
    assert scheduler.max_steps == model.total == 1500
    assert "190 iterations; the schedules span 1500 (at least 1500" in lines[0]
    # A budget that allows more steps than the floor schedules over its own T.
    clock = _FakeClock()
    monkeypatch.setattr(training_budget.time, "perf_counter", clock)
    trainer, scheduler, model = _fake_trainer(clock, seconds_per_step=0.01)
    budget = TrainingTimeBudget(trainer, budget_s=100.0, max_iterations=30_000, schedule_min_steps=1500)
    assert _run(trainer, 30_000) == budget.total_steps == scheduler.max_steps == model.total > 1500


# ------------------------------------------------------------------------------------ CPU defaults


def test_cpu_defaults_only_on_a_cpu_and_only_where_nothing_was_set():
    import tyro

    from sparsepose_method.method_configs import CPU_MAX_ITERATIONS, CPU_TIME_BUDGET_S, sparsepose_config

    gpu = sparsepose_config(cuda=True)
    assert gpu.pipeline.time_budget_s is None and gpu.max_num_iterations == 5000
    assert gpu.pipeline.datamanager.train_num_rays_per_batch == 4096
    cpu = sparsepose_config(cuda=False)
    assert cpu.pipeline.time_budget_s == CPU_TIME_BUDGET_S and cpu.max_num_iterations == CPU_MAX_ITERATIONS
    assert cpu.pipeline.datamanager.train_num_rays_per_batch == 1024

    def chosen(args):
        config = tyro.cli(type(cpu), default=sparsepose_config(cuda=False), args=args)
        defaults = config.pipeline.machine_defaults
        return config, resolve_budget(
            config.pipeline.time_budget_s, config.max_num_iterations, defaults["time_budget_s"], defaults["max_num_iterations"]
        )

    _, nothing_set = chosen([])
    assert nothing_set.budget_s == CPU_TIME_BUDGET_S
    _, iterations_set = chosen(["--max-num-iterations", "600"])
    assert iterations_set.budget_s is None and iterations_set.max_iterations == 600
    config, budget_set = chosen(["--pipeline.time-budget-s", "300", "--pipeline.datamanager.train-num-rays-per-batch", "2048"])
    assert budget_set.budget_s == 300.0 and config.pipeline.datamanager.train_num_rays_per_batch == 2048


# ------------------------------------------------------------------------------------ one real run


@pytest.mark.slow
@pytest.mark.serial  # compares training time with its budget
def test_tiny_budgeted_run_spans_its_schedules(tmp_path, fern_dir, capsys):
    from conftest import tiny_trainer_config, train

    config = tiny_trainer_config(fern_dir, tmp_path, steps=100_000)
    config.pipeline.time_budget_s = 8.0
    config.pipeline.schedule_min_steps = 0  # every schedule ends with the budget (the floor: test above)
    config.pipeline.progress_eval_points = 3
    config.steps_per_save = 10**9
    trainer = train(config)
    budget = trainer.pipeline.time_budget
    model = trainer.pipeline.model
    total = budget.total_steps
    assert total is not None and MEASURED < total < 100_000
    # Steps 0 .. T-1 trained at the measured pace, and the schedules were laid over T.
    assert int(model.schedule_total_steps) == total and int(model.train_step) == total - 1
    assert budget.train_seconds == pytest.approx(8.0, rel=0.35)
    # The L_M ramp spans the second half of T exactly: one step short of its end value at T - 1.
    ramp_steps = total - total * model.config.low_frequency_end_fraction
    expected = model.config.confidence_loss_max_mult * (1.0 - 1.0 / ramp_steps)
    assert model.confidence_loss_weight(total - 1) == pytest.approx(expected, rel=1e-6)
    # The L_U half ends at T / 2 (whether the plan turned L_U on for this scene or not).
    end = model.config.low_frequency_end_fraction
    assert low_frequency_phase(total // 2 - 1, model.total_steps, end) and not low_frequency_phase(total // 2 + 2, model.total_steps, end)
    assert torch.all(model.field.position_encoding.band_weights > 0.999)  # annealing finished
    lr = trainer.optimizers.schedulers["fields"].get_last_lr()[0]
    assert lr == pytest.approx(1e-4, rel=0.05)  # the decay ended at lr_final
    rows = read_progress(config.get_base_dir() / "progress.csv")
    assert rows[-1]["step"] == total - 1
    out = capsys.readouterr().out
    assert "training time budget 8 s" in out and f"{total} iterations" in out


@pytest.mark.slow
def test_a_run_resumed_from_before_its_t_was_measured_measures_it(tmp_path, fern_dir):
    """A checkpoint of a budgeted run saved before T was measured holds the schedules' held value, not a
    T: the resumed run measures T (taking the held value for T, it would never stop)."""
    from conftest import set_up_trainer, tiny_trainer_config, train

    first = tiny_trainer_config(fern_dir, tmp_path / "first", steps=10, depth_prior="none")
    first.pipeline.time_budget_s = 600.0  # capped at 10 steps: stops before the pace is measured
    first.pipeline.progress_eval_points = 0
    trainer = train(first)
    assert trainer.pipeline.time_budget.total_steps is None
    assert int(trainer.pipeline.model.schedule_total_steps) == training_budget.UNMEASURED_SCHEDULE_STEPS

    resumed = tiny_trainer_config(fern_dir, tmp_path / "resumed", steps=400, depth_prior="none")
    resumed.load_dir = first.get_base_dir() / "nerfstudio_models"
    resumed.pipeline.time_budget_s = 2.0
    resumed.pipeline.schedule_min_steps = 0
    resumed.pipeline.progress_eval_points = 0
    resumed.save_config()
    trainer = set_up_trainer(resumed)
    budget, model = trainer.pipeline.time_budget, trainer.pipeline.model
    assert trainer._start_step > 0 and budget.total_steps is None  # to be measured (before: resumed at 2^31 - 1)
    trainer.train()
    assert budget.seconds_per_step is not None  # measured on the resumed run
    assert int(model.schedule_total_steps) == budget.total_steps < 400
