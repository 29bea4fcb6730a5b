"""rl-zoo3's ExperimentManager with this project's hyperparameter files, checking an entry before anything is written."""

import contextlib
import os
import random
import shutil
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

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

if TYPE_CHECKING:  # the fleet engine's modules are imported when used (they need the experiments extra)
    from sb3_dbrm.zoo.fleet_study import FleetStudy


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
    - the tables of a new ``--storage`` database are made once, so that workers started together can share it;
    - with ``engine="fleet"``, ``-optimize`` trains each trial as one fleet of ``seeds_per_trial`` seeds
      (:mod:`sb3_dbrm.zoo.fleet_study`); the entry is checked against the fleet before anything is written.

    Takes the same arguments as rl-zoo3's, and:

    :param engine: ``"sb3"`` (rl-zoo3's trials, one SB3 model each) or ``"fleet"``
    :param seeds_per_trial: the members of each trial's fleet (``engine="fleet"``)
    :param command: the command line a new study records (default: this process's)
    """

    def __init__(
        self, *args: Any, engine: str = "sb3", seeds_per_trial: int = 16, command: str | None = None, **kwargs: Any
    ) -> None:
        super().__init__(*args, **kwargs)
        check_flags({name: getattr(self, name) for name in FLAG_MINIMUMS})
        if kwargs.get("config") is None and self.algo in ZOO_ALGOS:
            self.config = str(hyperparams_path(self.algo))
        if engine not in ("sb3", "fleet"):
            raise ZooConfigError(f"--engine must be sb3 or fleet (got {engine!r})")
        self.engine = engine
        self.seeds_per_trial = seeds_per_trial
        self.command = command if command is not None else " ".join(sys.orig_argv)
        self._entry: dict[str, Any] = {}
        self._fleet_kwargs: dict[str, Any] = {}
        self._noise_level = 0.0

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
        self._entry = dict(saved_hyperparams)
        return hyperparams, saved_hyperparams

    def _entries_hint(self) -> str:
        if not self.config.endswith((".yml", ".yaml")):
            return ""
        with open(self.config) as file:
            entries = yaml.safe_load(file) or {}
        return f"; its entries: {', '.join(entries)} (add one, or pass -conf)"

    def _preprocess_hyperparams(self, hyperparams: dict[str, Any]) -> tuple[dict[str, Any], Any, Any, Any]:
        if self.engine == "fleet":
            self._check_fleet_entry(hyperparams)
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
        if self.engine == "fleet":
            self._check_fleet_kwargs(processed[0])
        return processed

    def _check_fleet_entry(self, hyperparams: dict[str, Any]) -> None:
        """Refuse, for the fleet, what rl-zoo3 would apply to its envs."""
        from sb3_dbrm.zoo.fleet_trials import UNSUPPORTED_ZOO_KEYS

        where = f"{self._where}: --engine fleet"
        given = sorted(key for key in UNSUPPORTED_ZOO_KEYS if hyperparams.get(key) not in (None, False, {}, []))
        if given:
            raise ZooConfigError(f"{where} steps the bare env (batched), without {', '.join(given)}")
        if hyperparams.get("n_envs", 1) != 1:
            raise ZooConfigError(f"{where}: each member steps one env: n_envs must be 1 (got {hyperparams['n_envs']})")
        env_kwargs = {**hyperparams.get("env_kwargs", {}), **(self.env_kwargs or {})}
        if set(env_kwargs) - {"noise_level"}:
            raise ZooConfigError(f"{where} takes only noise_level as env_kwargs (got {env_kwargs})")
        if self.eval_env_kwargs and self.eval_env_kwargs != env_kwargs:
            raise ZooConfigError(f"{where} evaluates each member in its own training env: no --eval-env-kwargs")
        self._noise_level = float(env_kwargs.get("noise_level", 0.0))

    def _check_fleet_kwargs(self, processed: dict[str, Any]) -> None:
        """The entry as a fleet's arguments, checked by building a fleet of one with them."""
        from sb3_dbrm.fleet import Fleet
        from sb3_dbrm.zoo.fleet_trials import fleet_hyperparams

        where = f"{self._where}: --engine fleet"
        self._fleet_kwargs = fleet_hyperparams(self.algo, processed, self._where)
        if self.n_evaluations is not None and self.n_evaluations > self.n_timesteps:
            raise ZooConfigError(
                f"--n-evaluations {self.n_evaluations} must be at most the run's {self.n_timesteps} steps (-n)"
            )
        try:
            Fleet(self.algo, self.env_name.gym_id, seeds=[0], noise_level=self._noise_level, **self._fleet_kwargs).close()
        except (ValueError, TypeError) as error:
            raise ZooConfigError(f"{where}: {error}") from None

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
        if self.engine == "fleet":
            self.fleet_study().run()
            return
        super().hyperparameters_optimization()

    def fleet_study(self) -> "FleetStudy":
        """This worker's part of the fleet study (after :meth:`setup_experiment`)."""
        from sb3_dbrm.zoo.fleet_study import FleetStudy

        report = (
            f"report_{self.env_name}_{self.n_trials}-trials-{self.n_timesteps}-{self.sampler}-{self.pruner}"
            f"_fleet-{self.seeds_per_trial}_{int(time.time())}"
        )
        return FleetStudy(
            algo=self.algo,
            env_id=self.env_name.gym_id,
            hyperparams=self._fleet_kwargs,
            entry=self._entry,
            n_timesteps=int(self.n_timesteps),
            seeds_per_trial=self.seeds_per_trial,
            n_evaluations=int(self.n_evaluations),
            eval_episodes=self.n_eval_episodes,
            sampler=self._create_sampler(self.sampler),
            pruner=self._create_pruner(self.pruner),
            storage=self.storage,
            study_name=self.study_name,
            n_trials=self.n_trials,
            max_total_trials=self.max_total_trials,
            n_jobs=self.n_jobs,
            command=self.command,
            report_folder=Path(self.log_folder) / self.algo / report,
            noise_level=self._noise_level,
            device=self.device,
            optimization_log_path=self.optimization_log_path,
            plots=not self.no_optim_plots,
            verbose=self.verbose,
        )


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
