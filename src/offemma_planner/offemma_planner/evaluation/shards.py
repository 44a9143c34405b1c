"""Which block of the frames one shard of a split replay takes, ROS-free.

A long evaluation is split over machines by the batch scheduler people already run: a SLURM
job array or an indexed Kubernetes Job starts N copies of one replay command, and each copy
(`--shard I/N`, or `--shard auto` to read I and N from the scheduler's variables) replays
the I-th of N contiguous blocks of the frames. Contiguous, so that each block's odometry
(history before its first frame, ground truth after its last) is one stretch of the bag;
merge.py then writes one report from the shards' frames. `offemma-scenario build --shard`
takes the same I/N for its block of the cases.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TypeVar

from offemma_planner.core.errors import UsageError

T = TypeVar('T')

SLURM_ID, SLURM_COUNT = 'SLURM_ARRAY_TASK_ID', 'SLURM_ARRAY_TASK_COUNT'
SLURM_MIN, SLURM_STEP = 'SLURM_ARRAY_TASK_MIN', 'SLURM_ARRAY_TASK_STEP'
SLURM_MAX = 'SLURM_ARRAY_TASK_MAX'
KUBERNETES_INDEX = 'JOB_COMPLETION_INDEX'


@dataclass(frozen=True)
class Shard:
    """Shard `index` (0-based) of `count`."""

    index: int
    count: int

    def __post_init__(self) -> None:
        if self.count < 1 or not 0 <= self.index < self.count:
            raise UsageError(f'shard {self.index}/{self.count}: need 0 <= I < N and N >= 1')

    def __str__(self) -> str:
        return f'{self.index}/{self.count}'

    def block(self, frames: Sequence[T]) -> list[T]:
        """This shard's contiguous block: the blocks of all shards partition `frames` in
        order, and their sizes differ by at most one."""
        total = len(frames)
        start = self.index * total // self.count
        end = (self.index + 1) * total // self.count
        return list(frames[start:end])

    def to_json(self) -> dict[str, int]:
        return {'index': self.index, 'count': self.count}


def _integer(value: str, what: str) -> int:
    try:
        return int(value)
    except ValueError:
        raise UsageError(f'{what} must be an integer, got {value!r}') from None


def _slurm_index(environ: Mapping[str, str], count: int | None) -> Shard:
    """The array task's place in its array: (ID - MIN) / STEP of COUNT tasks, every value
    checked against the others (an id between the steps, past MAX or COUNT is refused)."""
    task = _integer(environ[SLURM_ID], SLURM_ID)
    first = _integer(environ.get(SLURM_MIN, '0'), SLURM_MIN)
    step = _integer(environ.get(SLURM_STEP, '1'), SLURM_STEP)
    tasks = _integer(environ[SLURM_COUNT], SLURM_COUNT) if SLURM_COUNT in environ else count
    if tasks is None:
        raise UsageError(f'--shard auto: {SLURM_ID} is set but {SLURM_COUNT} is not; '
                         'give the count as --shard auto/N')
    if count is not None and count != tasks:
        raise UsageError(f'--shard auto/{count}: the SLURM array has {tasks} tasks')
    values = (f'{SLURM_ID}={task}, {SLURM_MIN}={first}, {SLURM_STEP}={step}, '
              f'{SLURM_COUNT}={tasks}')
    if step < 1 or tasks < 1:
        raise UsageError(f'--shard auto: {values}: the step and the count must be at least 1')
    index, off_step = divmod(task - first, step)
    if off_step or not 0 <= index < tasks:
        raise UsageError(f'--shard auto: {values}: the id is not MIN + k * STEP with '
                         '0 <= k < COUNT (an array of another shape, e.g. a list of ids?)')
    if SLURM_MAX in environ:
        last = _integer(environ[SLURM_MAX], SLURM_MAX)
        if last != first + (tasks - 1) * step:
            raise UsageError(f'--shard auto: {values}, {SLURM_MAX}={last}: MAX is not MIN + '
                             '(COUNT - 1) * STEP (an array of another shape, e.g. a list of '
                             'ids?)')
    return Shard(index, tasks)


def _from_scheduler(count: int | None, environ: Mapping[str, str]) -> Shard:
    """I (and N) from a SLURM array or an indexed Kubernetes Job; count: from `auto/N`."""
    if SLURM_ID in environ and KUBERNETES_INDEX in environ:
        raise UsageError(f'--shard auto: both {SLURM_ID} ({environ[SLURM_ID]}, a SLURM '
                         f'array) and {KUBERNETES_INDEX} ({environ[KUBERNETES_INDEX]}, an '
                         'indexed Kubernetes Job) are set; unset the one that does not '
                         'apply or use --shard I/N')
    if SLURM_ID in environ:
        return _slurm_index(environ, count)
    if KUBERNETES_INDEX in environ:
        if count is None:
            raise UsageError(f'--shard auto: {KUBERNETES_INDEX} is set (an indexed Kubernetes '
                             "Job) but the count is not: give the Job's completions as "
                             '--shard auto/N')
        index = _integer(environ[KUBERNETES_INDEX], KUBERNETES_INDEX)
        if not 0 <= index < count:
            raise UsageError(f'--shard auto/{count}: {KUBERNETES_INDEX}={index}: need '
                             '0 <= I < N')
        return Shard(index, count)
    raise UsageError(f'--shard auto: neither {SLURM_ID} (a SLURM array) nor '
                     f'{KUBERNETES_INDEX} (an indexed Kubernetes Job) is set; use --shard I/N')


def parse_shard(text: str, environ: Mapping[str, str]) -> Shard:
    """`I/N`, `auto` or `auto/N` as a Shard; a UsageError saying what is wrong."""
    head, slash, tail = text.strip().partition('/')
    if head == 'auto':
        return _from_scheduler(_integer(tail, 'the N of --shard auto/N') if slash else None,
                               environ)
    if not slash:
        raise UsageError(f'--shard takes I/N (e.g. 0/4), auto or auto/N, not {text!r}')
    index = _integer(head, 'the I of --shard I/N')
    count = _integer(tail, 'the N of --shard I/N')
    if count < 1 or not 0 <= index < count:
        raise UsageError(f'--shard takes I/N with 0 <= I < N (need 0 <= I < N and N >= 1), '
                         f'not {text.strip()!r}')
    return Shard(index, count)


def shard_value_joined(argv: Sequence[str]) -> list[str]:
    """argv with `--shard -1/2` written `--shard=-1/2`: argparse takes a value that starts
    with '-' for an option (its "expected one argument"), so that parse_shard can say what is
    wrong with it."""
    out = list(argv)
    for k in range(len(out) - 1):
        if out[k] == '--shard' and out[k + 1][:1] == '-' and out[k + 1][1:2].isdigit():
            out[k:k + 2] = [f'--shard={out[k + 1]}']
            break
    return out
