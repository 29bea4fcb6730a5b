"""
The documentation's code blocks as tests (Sybil): every ``python`` block of ``README.md`` and ``docs/**/*.md``
runs, in order, each page in one namespace and in a fresh temporary folder (what a block writes, ``runs/``,
``model.zip``, goes there).

The budget is small: SB3's ``learn()`` stops after :data:`DOCS_TIMESTEPS` steps whatever it is given, so that a
page can show the run lengths a user would choose (``learn(100_000)``) and still run in seconds. A block that
cannot run at that budget (a fleet or a sweep of many agents, a dataset of millions of transitions) or is not
code to run (a signature) carries ``<!-- skip: next "why" -->`` just above it, which Sybil reports as skipped
with that reason. Shell (``bash``) and YAML blocks are not run: the commands are tested in ``tests/`` (the zoo's
in ``test_zoo.py``, the reproduction's in ``test_reproduce.py``, ...).
"""

import os
import tempfile
from pathlib import Path
from typing import Any

import torch as th
from sybil import Sybil
from sybil.parsers.markdown import PythonCodeBlockParser, SkipParser

# As in tests/conftest.py: tiny networks run fastest single-threaded, and pytest-xdist already uses every core
th.set_num_threads(1)
os.environ.setdefault("OMP_NUM_THREADS", "1")

# learn()'s steps in a docs test: past the thesis settings' learning_starts (1 000), so that updates run
DOCS_TIMESTEPS = 1_200


def _setup(namespace: dict[str, Any]) -> None:
    from stable_baselines3.common.base_class import BaseAlgorithm

    setup_learn = BaseAlgorithm._setup_learn

    def capped(self: BaseAlgorithm, total_timesteps: int, *args: Any, **kwargs: Any) -> Any:
        return setup_learn(self, min(total_timesteps, DOCS_TIMESTEPS), *args, **kwargs)

    namespace["_docs_restore"] = (os.getcwd(), setup_learn)
    BaseAlgorithm._setup_learn = capped  # type: ignore[method-assign]
    os.chdir(tempfile.mkdtemp(prefix="sb3_dbrm_docs_"))


def _teardown(namespace: dict[str, Any]) -> None:
    from stable_baselines3.common.base_class import BaseAlgorithm

    cwd, setup_learn = namespace["_docs_restore"]
    BaseAlgorithm._setup_learn = setup_learn  # type: ignore[method-assign]
    os.chdir(cwd)


pytest_collect_file = Sybil(
    parsers=[PythonCodeBlockParser(), SkipParser()],
    patterns=["README.md", "docs/*.md", "docs/**/*.md"],
    excludes=["docs/_build/**"],
    setup=_setup,
    teardown=_teardown,
    path=str(Path(__file__).parent),
).pytest()


def pytest_collection_modifyitems(items: list[Any]) -> None:
    """Keep each page's blocks on one pytest-xdist worker (``--dist loadgroup``): they share one namespace."""
    import pytest

    for item in items:
        path = Path(str(item.path))
        if path.suffix == ".md":
            item.add_marker(pytest.mark.xdist_group(f"docs:{path}"))
