"""
``reproduce --reuse-from DIR``: take into a reproduction's record the finished runs of another profile's output folder
whose configuration is the same in both profiles.

A semi-gradient candidate (:data:`~sb3_dbrm.experiments.profiles.SEMIGRADIENT_PROFILES`) changes only its DBRM and
p-norm runs; its Q-learning arms, DSBRM and the datasets' collectors are the base profile's runs, to the last
hyperparameter, so their recorded rows (``results.csv``, ``runs.csv``, ``bias_terms.csv``) are copied instead of
trained again. Training is deterministic per seed on the CPU for one version of the code; rows recorded by an older
version (the fleet's arithmetic changed when its members were made bit-identical to their SB3 class) are draws of
the same runs with other rounding, not the numbers today's code would give seed for seed. A run is copied only
when its :class:`~sb3_dbrm.experiments.configs.RunConfig` in this profile equals the one in the source's profile
(every field: algorithm, env, seed, length, hyperparameters, evaluation protocol, dataset) and the source's record
holds all of its evaluations; the rest train here. Rows this folder holds already are kept, not replaced.
"""

import os
from collections.abc import Iterable
from pathlib import Path

import pandas as pd

from sb3_dbrm.experiments.configs import RunConfig
from sb3_dbrm.experiments.profiles import profile_spec
from sb3_dbrm.experiments.record import KEY, Record, write_record


def identical_runs(sweeps: Iterable[str], profile: str, source_profile: str) -> dict[str, list[RunConfig]]:
    """
    The runs of some sweeps whose configuration is the same in two profiles.

    :param sweeps: keys of :data:`~sb3_dbrm.experiments.profiles.SPEC_FILES`
    :param profile: this reproduction's profile
    :param source_profile: the other profile
    :return: per sweep, its runs (of ``profile``) equal to the other profile's run of the same id
    """
    identical = {}
    for name in dict.fromkeys(sweeps):
        theirs = {run.run_id: run for run in profile_spec(name, source_profile).runs}
        identical[name] = [run for run in profile_spec(name, profile).runs if theirs.get(run.run_id) == run]
    return identical


def reuse_record(
    source: str | os.PathLike, out: str | os.PathLike, sweeps: Iterable[str], profile: str, source_profile: str
) -> int:
    """
    Copy into ``out``'s record the finished runs of ``source``'s whose configuration is the same in both profiles.

    :param source: the other reproduction's output folder (its ``results.csv`` and the files beside it)
    :param out: this reproduction's output folder
    :param sweeps: the sweeps this reproduction reads
    :param profile: this reproduction's profile
    :param source_profile: the profile that made ``source``
    :return: the runs copied (those ``out`` held already not counted)
    """
    theirs, mine = Record.read(source), Record.read(out)
    keys: set[tuple[str, str]] = set()
    for name, runs in identical_runs(sweeps, profile, source_profile).items():
        if not runs:
            continue
        spec = profile_spec(name, profile)
        held = mine.finished(spec)
        finished = theirs.finished(spec)
        keys |= {(spec.name, run.run_id) for run in runs if run.run_id in finished and run.run_id not in held}
    if not keys:
        return 0

    def taken(frame: pd.DataFrame) -> pd.DataFrame:
        return frame[[key in keys for key in zip(frame["sweep"], frame["run_id"], strict=True)]]

    results = pd.concat([frame for frame in (mine.results, taken(theirs.results)) if not frame.empty], ignore_index=True)
    seconds = {**{key: value for key, value in theirs.seconds.items() if key in keys}, **mine.seconds}
    biases = [
        frame for frame in (mine.bias, taken(theirs.bias) if len(theirs.bias) else None) if frame is not None and len(frame)
    ]
    bias = pd.concat(biases, ignore_index=True).drop_duplicates(subset=KEY, keep="first") if biases else None
    write_record(Path(out), results, seconds, bias, mine.drift)
    return len(keys)
