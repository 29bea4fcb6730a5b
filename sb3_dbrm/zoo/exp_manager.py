"""rl-zoo3's ExperimentManager with this project's hyperparameter files, checking an entry before anything is written."""

import contextlib
import os
import random
import shutil
import time
from typing import Any

import optuna
import rl_zoo3.exp_manager
import sqlalchemy.exc
import yaml
from rl_zoo3.exp_manager import ExperimentManager
from rl_zoo3.utils import ALGOS
from stable_baselines3.common.vec_env import VecEnv

from sb3_dbrm.dsbrm import DSBRM
from sb3_dbrm.wrappers.double_sample import DoubleSampleWrapper
from sb3_dbrm.zoo.registry import ZOO_ALGOS, hyperparams_path
from sb3_dbrm.zoo.validation import (
    FLAG_MINIMUMS,
    ZooConfigError,
    check_constructor_args,
    check_entry,
    check_env_kwargs,
    check_flags,
)


class ZooExperimentManager(ExperimentManager):
    """
    rl-zoo3's :class:`~rl_zoo3.exp_manager.ExperimentManager`, with these changes:

    - for this project's algorithms (``dbrm``, ``pnorm_dbrm``, ``dsbrm``) the default hyperparameter file is
      the one shipped in ``sb3_dbrm/hyperparams/`` (an explicit ``-conf`` still wins);
    - DSBRM's training envs are wrapped in :class:`~sb3_dbrm.wrappers.DoubleSampleWrapper` inside ``Monitor``
      (as DSBRM wraps a single env itself), so that they carry second samples; its evaluation envs are not;
    - the entry is checked against the algorithm's constructor before the log folder is created
      (:mod:`sb3_dbrm.zoo.validation`), and a refused entry raises :class:`ZooConfigError`;
    - if setting up fails all the same, the run folder it created is removed again;
    - the tables of a new ``--storage`` database are made once, so that workers started together can share it.

    Takes the same arguments as rl-zoo3's.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        check_flags({name: getattr(self, name) for name in FLAG_MINIMUMS})
        if kwargs.get("config") is None and self.algo in ZOO_ALGOS:
            self.config = str(hyperparams_path(self.algo))

    @property
    def _where(self) -> str:
        params = " and -params" if self.custom_hyperparams else ""
        return f"{self.algo} on {self.env_name.gym_id} ({self.config}{params})"

    def read_hyperparameters(self) -> tuple[dict[str, Any], dict[str, Any]]:
        if self.config.endswith((".yml", ".yaml")) and not os.path.isfile(self.config):
            raise ZooConfigError(f"hyperparameter file not found: {self.config}")
        try:
            hyperparams, saved_hyperparams = super().read_hyperparameters()
        except ValueError as error:
            # No entry for this env id
            raise ZooConfigError(f"{error}{self._entries_hint()}") from error
        check_entry(self.algo, ALGOS[self.algo], hyperparams, self._where, n_timesteps_given=self.n_timesteps > 0)
        return hyperparams, saved_hyperparams

    def _entries_hint(self) -> str:
        if not self.config.endswith((".yml", ".yaml")):
            return ""
        with open(self.config) as file:
            entries = yaml.safe_load(file) or {}
        return f"; its entries: {', '.join(entries)} (add one, or pass -conf)"

    def _preprocess_hyperparams(self, hyperparams: dict[str, Any]) -> tuple[dict[str, Any], Any, Any, Any]:
        try:
            processed = super()._preprocess_hyperparams(hyperparams)
        except Exception as error:
            # A wrapper, callback or policy_kwargs string that does not import or evaluate
            raise ZooConfigError(f"{self._where}: {type(error).__name__}: {error}") from error
        check_constructor_args(self.algo, ALGOS[self.algo], processed[0], self._where)
        # the entry's env_kwargs, or the command line's over them
        for where, env_kwargs in (("env_kwargs", self.env_kwargs), ("eval_env_kwargs", self.eval_env_kwargs)):
            if env_kwargs:
                check_env_kwargs(self.env_name.gym_id, env_kwargs, f"{self._where}: {where}")
        return processed

    def setup_experiment(self) -> Any:
        # Folders this run would create: nothing of a run that fails to start is left behind
        new_folders = [path for path in (self.log_folder, self.log_path, self.save_path) if not os.path.exists(path)]
        try:
            return super().setup_experiment()
        except BaseException:
            if self.save_path in new_folders:
                shutil.rmtree(self.save_path, ignore_errors=True)
            for path in (self.log_path, self.log_folder):
                if path in new_folders:
                    # only if empty: a parallel run may have written there since
                    with contextlib.suppress(OSError):
                        os.rmdir(path)
            raise

    def create_envs(self, n_envs: int, eval_env: bool = False, no_log: bool = False) -> VecEnv:
        if eval_env or not issubclass(ALGOS[self.algo], DSBRM):
            return super().create_envs(n_envs, eval_env, no_log)
        make_vec_env = rl_zoo3.exp_manager.make_vec_env

        def double_sampled(env_id: Any, *args: Any, **kwargs: Any) -> VecEnv:
            # rl-zoo3 passes a callable that makes the bare env; Monitor and env_wrapper go around this one
            return make_vec_env(lambda **env_kwargs: DoubleSampleWrapper(env_id(**env_kwargs)), *args, **kwargs)

        rl_zoo3.exp_manager.make_vec_env = double_sampled
        try:
            return super().create_envs(n_envs, eval_env, no_log)
        finally:
            rl_zoo3.exp_manager.make_vec_env = make_vec_env

    def hyperparameters_optimization(self) -> None:
        if self.storage is not None and not self.storage.endswith(".log"):  # a .log path is a journal file
            create_storage_tables(self.storage)
        super().hyperparameters_optimization()


def create_storage_tables(storage: str, attempts: int = 5) -> None:
    """
    Create the tables of an Optuna database, if it has none yet.

    Workers started together on a new database race to create them, and all but one fail with a
    unique-constraint error when each opens it; here the losers wait and find the tables made.

    :param storage: the database URL (``sqlite:///study.db``, ``postgresql://...``)
    :param attempts: how often to try
    """
    for attempt in range(attempts):
        try:
            optuna.storages.RDBStorage(storage)
            return
        except sqlalchemy.exc.SQLAlchemyError:
            if attempt == attempts - 1:
                raise
            time.sleep(0.5 + random.random())
