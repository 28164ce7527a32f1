"""Wall-time training budgets: how many iterations fit, measured on the run itself.

A budget replaces a fixed iteration count: training runs a few steps, measures the time per step,
and sets the total T that fills the budget (set again twice from the pace since). Until then the
schedules hold their start values; everything scheduled then spans the budget's T, or at least
:data:`SCHEDULE_MIN_STEPS` where the pipeline asks for it (a short budget then trains as the first
part of a longer run): the learning-rate decays, and in sparsepose the frequency annealing (its depth
losses' halves follow the run's own T by default: ``SparsePoseModelConfig.depth_loss_span``).

- :func:`resolve_budget` decides between a budget and a fixed count from the options (pure);
- :func:`iterations_for_budget` is the arithmetic (pure);
- :class:`TrainingTimeBudget` is the glue: it times a nerfstudio trainer's iterations, applies T once
  it is measured (:func:`apply_total_steps`) and stops the trainer after step T - 1.

Training time means the time of the training iterations (forward, backward, optimizer step),
as :class:`~sparsepose_method.eval.progress.TrainingProgress` counts it; held-out evaluations, the
front end and start-up come on top.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, List, Optional

import torch

MEASURE_FROM_STEP = 5
"""Steps before this one are not timed: the first ones build caches and kernels (measured ~2x slower)."""
MEASURE_STEPS = 20
"""Steps averaged for the time per step."""
MIN_MEASURE_STEPS = 3
WINDOW_BUDGET_FRACTION = 0.05
"""The window ends early (after at least MIN_MEASURE_STEPS) once it has used this share of the budget,
so that slow steps do not spend a short budget on measuring (one process only: the ranks of a
distributed run must end it at the same step)."""
CORRECT_AT_FRACTIONS = (0.2, 0.75)
"""At these fractions of T, T is set again from the mean step time since the last setting. Measured:
the first steps ran ~10-25% slower than the run's average (300-s budgets ended at 276 s on fern and
230 s on horns) and a 1200-s run on horns ran 6% over (its second half was slower). Each correction
moves the schedules by a few percent of their length at most."""


SCHEDULE_MIN_STEPS = 1500
"""The schedules of a budgeted run span at least this many steps: a budget that allows fewer trains as
the first part of a run this long and stops after its own T. Why (``benchmarks/results/nvs_schedule``,
5-minute budgets on a 2-core CPU, 300-550 steps): laid over so few steps, the learning rates decayed
to their end values and the annealing finished before the field had fitted the training views (the
fox's RGB loss at its end was above what it had been at a third of the run). Trained as the first
quarter of a 4x longer schedule, the phone captures gained over seeds (fox +2.9 dB on 3 of 3 seeds,
wooden bird +1.5 on 2 of 2, beer can +2.8 on 2 of 3) and the five paper scenes +0.2 on average on
one seed (-0.4 to +0.7). 1500 is about the steps of the 20-minute runs, whose schedules it leaves as
they were; a GPU's 5000 iterations are not budgeted by default. Since issue 38 the depth losses'
two halves follow the run's own T instead (``SparsePoseModelConfig.depth_loss_span``): laid over the
floor, a 5-minute run never reached L_M."""


UNMEASURED_SCHEDULE_STEPS = 2**31 - 1
"""What the schedules span until the budget has measured T: so long that they hold their start values
(the learning rates at their initial values, the frequency annealing at its first bands) and then only
move forward. Laid over the iteration cap instead, a budget capped at 650 steps (``--max-num-iterations
650`` with a budget, as the benchmarks' fixed-step studies run) opened about 0.9 band in its first 25
steps and closed it again when T was set, so a capped study did not train the run a budget trains;
with them held, a run capped at N steps ends bitwise as the budget that stopped at N. An uncapped
budget (ns-train's CPU cap of 30000) already held them to within 0.2% of the annealing. On the beer
can the change moved 650-step held-out PSNR by -2.5 and +3.5 dB (two seeds): that is the scene's
spread from a perturbation of the first steps, not a gain (``benchmarks/results/provisional_schedule``)."""


def schedule_length(run_steps: int, stretch: float = 1.0, min_steps: int = 0) -> int:
    """Steps the schedules span for a run that trains ``run_steps``.

    Returns ``max(round(run_steps * stretch), min_steps, run_steps)``.

    Convention: ``stretch`` below 1 raises (schedules never end before training does); ``min_steps``
    at or below the stretched length changes nothing.
    """
    if not stretch >= 1.0:
        raise ValueError(f"the schedule stretch must be at least 1, got {stretch}")
    return int(max(round(int(run_steps) * float(stretch)), int(min_steps), int(run_steps)))


@dataclass(frozen=True)
class BudgetChoice:
    """What :func:`resolve_budget` decided."""

    budget_s: Optional[float]
    """Seconds of training, or None for a fixed iteration count."""
    max_iterations: int
    """The fixed count, or the most iterations a budget may set."""
    reason: str
    """One sentence for the start-up log."""


def resolve_budget(
    time_budget_s: Optional[float],
    max_num_iterations: int,
    default_time_budget_s: Optional[float],
    default_max_num_iterations: int,
) -> BudgetChoice:
    """Budget or fixed count, from the options and the method's registered defaults.

    Args:
        time_budget_s: ``--pipeline.time-budget-s`` (None: no budget).
        max_num_iterations: ``--max-num-iterations``.
        default_time_budget_s, default_max_num_iterations: the registered defaults of this machine
            (on a CPU the budget has a default, and the iteration default is only the budget's cap).

    Convention:
        An option that differs from its default was set by the user, and explicit options win: a
        user who sets ``--max-num-iterations`` but leaves the default budget gets exactly that many
        iterations. Both set: the budget, capped at that many. A budget <= 0 or not finite raises.
    """
    if time_budget_s is None:
        return BudgetChoice(None, int(max_num_iterations), f"{int(max_num_iterations)} iterations (no time budget)")
    if not math.isfinite(time_budget_s) or time_budget_s <= 0:
        raise ValueError(
            f"--pipeline.time-budget-s must be a positive number of seconds, got {time_budget_s}; "
            "pass None for a fixed --max-num-iterations."
        )
    iterations_set = int(max_num_iterations) != int(default_max_num_iterations)
    budget_is_default = default_time_budget_s is not None and float(time_budget_s) == float(default_time_budget_s)
    if iterations_set and budget_is_default:
        return BudgetChoice(
            None,
            int(max_num_iterations),
            f"{int(max_num_iterations)} iterations as set by --max-num-iterations (the default time budget of "
            f"{time_budget_s:g} s is not used; pass --pipeline.time-budget-s to cap the time as well)",
        )
    return BudgetChoice(
        float(time_budget_s),
        int(max_num_iterations),
        f"training time budget {time_budget_s:g} s: the iteration count is set from the measured time per step "
        f"after {MEASURE_FROM_STEP + MEASURE_STEPS} steps (at most {int(max_num_iterations)})",
    )


def iterations_for_budget(
    budget_s: float, elapsed_s: float, steps_done: int, seconds_per_step: float, max_iterations: int
) -> int:
    """Total iterations T so that the remaining steps at ``seconds_per_step`` fill the budget.

    Args:
        budget_s: training seconds in all.
        elapsed_s: training seconds spent in the ``steps_done`` steps so far.
        seconds_per_step: measured time of one step.
        max_iterations: upper bound of T.

    Returns:
        ``steps_done + floor((budget_s - elapsed_s) / seconds_per_step)``, clipped to
        ``[steps_done + 1, max_iterations]``.

    Convention:
        A budget already spent gives one more step (T = steps_done + 1), never fewer steps than were
        run. ``seconds_per_step <= 0`` raises.
    """
    if seconds_per_step <= 0 or not math.isfinite(seconds_per_step):
        raise ValueError(f"seconds_per_step must be positive, got {seconds_per_step}")
    remaining = max(budget_s - elapsed_s, 0.0)
    total = steps_done + int(remaining // seconds_per_step)
    return int(min(max(total, steps_done + 1), max(int(max_iterations), steps_done + 1)))


def _distributed() -> bool:
    import torch.distributed as dist

    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def _same_on_every_rank(total_steps: int) -> int:
    """Rank 0's T on every process of a distributed run (each measures its own pace, and replicas that
    stopped at different steps would wait on each other for ever). Every rank calls this at the same step."""
    import torch.distributed as dist

    if not _distributed():
        return int(total_steps)
    device = torch.device("cuda", torch.cuda.current_device()) if dist.get_backend() == "nccl" else torch.device("cpu")
    value = torch.tensor([int(total_steps)], dtype=torch.long, device=device)
    dist.broadcast(value, src=0)
    return int(value.item())


def apply_total_steps(trainer, total_steps: int, schedule_steps: Optional[int] = None) -> None:
    """Schedule everything over ``schedule_steps`` (default ``total_steps``): the optimizers' schedulers
    (``max_steps``) and the model's own schedules (``set_total_steps`` where it has one); and set
    ``trainer.config.max_num_iterations`` (what config.yml records) and the console's "% Done" and ETA
    (nerfstudio's writer reads its ``GLOBAL_BUFFER["max_iter"]``, set once from the iteration cap at
    start-up) to ``total_steps``, the steps that will run."""
    from nerfstudio.utils import writer

    trainer.config.max_num_iterations = int(total_steps)
    if "max_iter" in writer.GLOBAL_BUFFER:
        writer.GLOBAL_BUFFER["max_iter"] = int(total_steps)
    _set_schedule_steps(trainer, int(total_steps if schedule_steps is None else schedule_steps), int(total_steps))


def _set_schedule_steps(trainer, schedule_steps: int, run_steps: int) -> None:
    # nerfstudio's schedulers read max_steps from their config object at every step, and the trainer's
    # Optimizers holds those same objects.
    for group in trainer.optimizers.config.values():
        scheduler = group.get("scheduler") if isinstance(group, dict) else None
        if scheduler is not None and hasattr(scheduler, "max_steps"):
            scheduler.max_steps = schedule_steps
    model = getattr(trainer.pipeline.model, "module", trainer.pipeline.model)
    if hasattr(model, "set_total_steps"):
        model.set_total_steps(schedule_steps, run_steps=run_steps)


class TrainingTimeBudget:
    """Times ``trainer``'s iterations, sets T after the measuring steps (and again at
    :data:`CORRECT_AT_FRACTIONS` of T), stops after step T - 1. Until T is set, the schedules hold their
    start values (:data:`UNMEASURED_SCHEDULE_STEPS`), whatever the iteration cap.

    Args:
        trainer: a set-up nerfstudio ``Trainer``; its ``train_iteration`` is wrapped (wrap it before
            anything whose time should not count, e.g. a progress recorder that evaluates).
        budget_s: training seconds.
        max_iterations: the most T may be (the trainer's loop must run at least this long).
        announce: called with one line when T is set.
        schedule_stretch, schedule_min_steps: the schedules span :func:`schedule_length` steps (the
            run still stops after T): a short budget trains as the first part of a longer run would.

    ``listeners`` (callables of T) run whenever T is set, e.g. a progress recorder that spaces its
    evaluations over T. ``total_steps`` is None until measured; ``seconds_per_step`` likewise.
    """

    def __init__(
        self, trainer, budget_s: float, max_iterations: int, announce: Optional[Callable[[str], None]] = None,
        schedule_stretch: float = 1.0, schedule_min_steps: int = 0,
    ) -> None:
        schedule_length(1, schedule_stretch)  # refuses a stretch below 1 before training starts
        self.trainer = trainer
        self.schedule_stretch = float(schedule_stretch)
        self.schedule_min_steps = int(schedule_min_steps)
        self.schedule_steps: Optional[int] = None
        self.budget_s = float(budget_s)
        self.max_iterations = int(max_iterations)
        self.announce = announce
        self.listeners: List[Callable[[int], None]] = []
        self.total_steps: Optional[int] = None
        self.seconds_per_step: Optional[float] = None
        self.train_seconds = 0.0
        self.steps_done = 0
        self._window_seconds = 0.0
        self._window_steps = 0
        self._corrections_left = list(CORRECT_AT_FRACTIONS)
        self._mark_seconds = 0.0
        self._mark_steps = 0
        self._start_step = int(getattr(trainer, "_start_step", 0))
        if self._start_step == 0:  # a resumed run has its T from the checkpoint (see resume)
            _set_schedule_steps(trainer, UNMEASURED_SCHEDULE_STEPS, run_steps=0)
        self._wrapped = trainer.train_iteration
        trainer.train_iteration = self._train_iteration

    def _train_iteration(self, step: int):
        start = time.perf_counter()
        result = self._wrapped(step)
        if torch.cuda.is_available():
            torch.cuda.synchronize()
        seconds = time.perf_counter() - start
        self.train_seconds += seconds
        timed = self.steps_done >= MEASURE_FROM_STEP
        self.steps_done += 1
        if self.total_steps is None:
            if timed:
                self._window_seconds += seconds
                self._window_steps += 1
                if self._window_complete():
                    self._set_from_pace(self._window_seconds / self._window_steps)
        elif self._corrections_left and self._start_step + self.steps_done >= self._corrections_left[0] * self.total_steps:
            self._corrections_left.pop(0)
            self._set_from_pace((self.train_seconds - self._mark_seconds) / (self.steps_done - self._mark_steps))
        if self.total_steps is not None and step >= self.total_steps - 1:
            self.trainer.stop_training = True
        return result

    def _window_complete(self) -> bool:
        if self._window_steps >= MEASURE_STEPS:
            return True
        return (
            not _distributed()
            and self._window_steps >= MIN_MEASURE_STEPS
            and self._window_seconds >= WINDOW_BUDGET_FRACTION * self.budget_s
        )

    def _set_from_pace(self, seconds_per_step: float) -> None:
        self._mark_seconds, self._mark_steps = self.train_seconds, self.steps_done
        self.set_total_steps_from_measurement(seconds_per_step)

    def resume(self, total_steps: int) -> None:
        """A resumed run: T is the one measured before (no new measurement or correction); apply it and
        stop there."""
        self.total_steps = int(total_steps)
        self._corrections_left = []
        self._apply()

    def _apply(self) -> None:
        self.schedule_steps = schedule_length(self.total_steps, self.schedule_stretch, self.schedule_min_steps)
        apply_total_steps(self.trainer, self.total_steps, self.schedule_steps)

    def set_total_steps_from_measurement(self, seconds_per_step: float) -> int:
        """Set T from ``seconds_per_step`` and the time spent so far; apply it and tell the listeners."""
        self.seconds_per_step = float(seconds_per_step)
        steps_done = self._start_step + self.steps_done
        total_steps = iterations_for_budget(
            self.budget_s, self.train_seconds, steps_done, self.seconds_per_step, self.max_iterations
        )
        self.total_steps = _same_on_every_rank(total_steps)
        self._apply()
        for listener in self.listeners:
            listener(self.total_steps)
        if self.announce is not None:
            capped = " (capped by --max-num-iterations)" if self.total_steps >= self.max_iterations else ""
            settings_done = len(CORRECT_AT_FRACTIONS) - len(self._corrections_left)
            again = f" (set again from the pace since, {settings_done} of {len(CORRECT_AT_FRACTIONS)})" if settings_done else ""
            why = (f"at least {self.schedule_min_steps}" if self.schedule_steps == self.schedule_min_steps
                   else f"{self.schedule_stretch:g}x the iterations")
            longer = (f"; the schedules span {self.schedule_steps} ({why}: a short budget trains as the first "
                      "part of a longer run)" if self.schedule_steps > self.total_steps else "")
            self.announce(
                f"time budget {self.budget_s:g} s at {self.seconds_per_step:.3f} s per step: "
                f"{self.total_steps} iterations{capped}{again}{longer}"
            )
        return self.total_steps
