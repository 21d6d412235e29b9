"""Writing a dataset in Minari's format, atomically, with the env's spec, D4RL's reference returns and how it was
made (under the metadata key MADE_WITH); and where Minari keeps datasets."""

from __future__ import annotations

import contextlib
import functools
import os
import shutil
import tempfile
import warnings
from collections.abc import Iterator
from pathlib import Path

import gymnasium as gym
import minari
from minari.dataset.minari_dataset import parse_dataset_id
from minari.namespace import create_namespace, list_local_namespaces
from minari.storage import get_dataset_path

from experiments.offline.collect import Episode
from experiments.offline.d4rl import REF_RETURNS
from experiments.shared.runner import code_revision

AUTHOR = "cleanrl-alh (experiments/make_datasets.py)"
MADE_WITH = "alh_made_with"  # the metadata key that says how a dataset was made


@contextlib.contextmanager
def datasets_path(path: Path) -> Iterator[None]:
    """Point Minari at another datasets folder for a while (it reads MINARI_DATASETS_PATH at every call)."""
    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(path)
    try:
        yield
    finally:
        if previous is None:
            del os.environ["MINARI_DATASETS_PATH"]
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous


def dataset_exists(dataset_id: str) -> bool:
    """Whether Minari would load ``dataset_id`` from the datasets folder (it looks for its data/)."""
    return (get_dataset_path(dataset_id) / "data").is_dir()


@functools.cache
def code_version() -> str:
    """The commit of this repository, so that a dataset names the code that made it."""
    return f"cleanrl-alh experiments/make_datasets.py, commit {code_revision()['commit'] or 'unknown'}"


def write_dataset(dataset_id: str, episodes: list[Episode], env_id: str, *, algorithm_name: str, description: str,
                  made_with: dict, overwrite: bool = False) -> minari.MinariDataset:
    """Store ``episodes`` as the Minari dataset ``dataset_id`` of ``env_id`` and return it, loaded back.

    The dataset records the env's spec (``recover_environment()`` makes the env again), D4RL's
    reference returns as ref_min_score / ref_max_score, ``algorithm_name``, ``description`` and,
    under the metadata key ``alh_made_with``, the JSON-able dict ``made_with``.

    Atomic: it is built in a hidden folder inside the datasets folder (same filesystem, and
    invisible to Minari's listings), then renamed into place, so a failure never leaves half a
    dataset under a valid id; the hidden folder goes in every case. With ``overwrite`` an existing
    dataset is replaced only once the new one is complete."""
    final = get_dataset_path(dataset_id)  # also creates the datasets folder, as Minari does
    if final.exists() and not overwrite:
        raise FileExistsError(f"dataset {dataset_id} already exists at {final}")
    spec = gym.spec(env_id)
    env = gym.make(spec)
    staging = Path(tempfile.mkdtemp(prefix=".building-", dir=get_dataset_path()))
    try:
        with datasets_path(staging), warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="`author_email` is set to None")
            built = minari.create_dataset_from_buffers(
                dataset_id, [e.to_buffer(env.observation_space, env.action_space) for e in episodes],
                env=spec, eval_env=spec, algorithm_name=algorithm_name, author=AUTHOR, code_permalink=code_version(),
                ref_min_score=REF_RETURNS[env_id][0], ref_max_score=REF_RETURNS[env_id][1], description=description)
            built.storage.update_metadata({MADE_WITH: made_with})
        namespace = parse_dataset_id(dataset_id)[0]
        if namespace not in list_local_namespaces():
            create_namespace(namespace, description=f"D4RL-style offline datasets of {env_id} made locally by "
                                                    "experiments/make_datasets.py")
        if final.exists():
            os.replace(final, staging / "previous")
        try:
            os.replace(staging / dataset_id, final)
        except BaseException:
            if (staging / "previous").exists():
                os.replace(staging / "previous", final)
            raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)
        env.close()
    return minari.load_dataset(dataset_id)
