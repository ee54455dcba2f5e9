"""The surface classifier: CatBoost's gradient-boosted oblivious trees on window features.

A model is one CatBoost `.cbm` file; its metadata carries the feature version, the feature set,
the window and the sample rate it was trained with, so a session cannot feed it other features.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from haptics.estimation.surface_features import FEATURE_VERSION, WindowSpec

MODEL_FORMAT = "telehaptics-surface-model"


class SurfaceModelError(ValueError):
    """A model file that is missing, unreadable, or from another feature version."""


@dataclass(frozen=True)
class TrainParams:
    """CatBoost's settings (002 names no values: these are CatBoost's usual ones, fewer trees).

    Args:
        iterations: trees.
        depth: depth of each symmetric tree.
        learning_rate: shrinkage.
        border_count: bins per feature (CatBoost's 254 costs 8x the time here for no accuracy).
        seed: CatBoost's random seed (training is deterministic for a seed and thread count).
        threads: CPU threads (default: the machine's cores).
    """

    iterations: int = 150
    depth: int = 6
    learning_rate: float = 0.15
    border_count: int = 64
    seed: int = 0
    threads: int | None = None


@dataclass(frozen=True)
class SurfaceModel:
    """A trained classifier and what it expects.

    Attributes:
        classifier: the CatBoostClassifier.
        spec: the windows and feature set.
        classes: class names in the order of `predict_proba`'s columns.
    """

    classifier: Any
    spec: WindowSpec
    classes: tuple[str, ...]

    def predict_proba(
        self, features: npt.NDArray[np.float64], threads: int = -1
    ) -> npt.NDArray[np.float64]:
        """(m, k) class probabilities of (m, f) feature rows (threads -1: all cores)."""
        features = np.atleast_2d(np.asarray(features, dtype=float))
        n_features = len(self.spec.feature_names)
        if features.shape[1] != n_features:
            raise SurfaceModelError(
                f"surface model: expects {n_features} features ({self.spec.feature_set} set), "
                f"got {features.shape[1]}"
            )
        return self.classifier.predict_proba(features, thread_count=threads)


def train(
    features: npt.NDArray[np.float64], labels: npt.ArrayLike, spec: WindowSpec, params: TrainParams
) -> SurfaceModel:
    """Fits a classifier.

    Args:
        features: (m, f) window features (`surface_features.window_features`).
        labels: (m,) class names.
        spec: how the features were made (stored with the model).
        params: CatBoost's settings.

    Returns:
        The `SurfaceModel`.
    """
    from catboost import CatBoostClassifier

    labels = np.asarray(labels).astype(str)
    classes = tuple(sorted(set(labels.tolist())))
    if len(classes) < 2:
        raise ValueError(f"surface model: training needs two classes or more, got {classes}")
    classifier = CatBoostClassifier(
        iterations=params.iterations,
        depth=params.depth,
        learning_rate=params.learning_rate,
        border_count=params.border_count,
        random_seed=params.seed,
        thread_count=params.threads or os.cpu_count() or 1,
        class_names=list(classes),
        loss_function="MultiClass",
        verbose=False,
        allow_writing_files=False,  # no catboost_info/ in the working directory
    )
    classifier.fit(np.asarray(features, dtype=float), labels)
    return SurfaceModel(classifier, spec, classes)


def save_model(model: SurfaceModel, path: Path, trained_on: dict[str, Any] | None = None) -> Path:
    """Writes the model and its feature description to one .cbm file.

    Args:
        model: the model.
        path: the file (.cbm).
        trained_on: what the training data was, kept in the metadata.

    Returns:
        The path written.
    """
    metadata = model.classifier.get_metadata()
    metadata["format"] = MODEL_FORMAT
    metadata["feature_version"] = str(FEATURE_VERSION)
    metadata["window_spec"] = json.dumps(asdict(model.spec))
    metadata["classes"] = json.dumps(list(model.classes))
    metadata["trained_on"] = json.dumps(trained_on or {})
    path.parent.mkdir(parents=True, exist_ok=True)
    model.classifier.save_model(str(path))
    return path


def load_model(path: Path | str) -> SurfaceModel:
    """Reads a model written by `save_model`.

    Args:
        path: the .cbm file.

    Returns:
        The model.

    Raises:
        SurfaceModelError: the file is missing, is not a CatBoost model, or was made by another
            feature version (naming both versions).
    """
    from catboost import CatBoostClassifier, CatBoostError

    path = Path(path)
    hint = "train one with `telehaptics experiment seed002` (it writes .../surface_model.cbm)"
    if not path.is_file():
        raise SurfaceModelError(f"surface model: no file at {path}; {hint}")
    classifier = CatBoostClassifier()
    try:
        classifier.load_model(str(path))
    except CatBoostError as exc:
        raise SurfaceModelError(f"surface model: {path} is not a CatBoost model ({exc})") from exc
    metadata = dict(classifier.get_metadata())
    if metadata.get("format") != MODEL_FORMAT:
        raise SurfaceModelError(
            f"surface model: {path} is a CatBoost model but not a telehaptics surface model "
            f"(no {MODEL_FORMAT!r} metadata); {hint}"
        )
    version = metadata.get("feature_version")
    if version != str(FEATURE_VERSION):
        raise SurfaceModelError(
            f"surface model: {path} was trained on feature version {version}; this telehaptics "
            f"computes version {FEATURE_VERSION}: retrain it ({hint})"
        )
    spec = WindowSpec(**json.loads(metadata["window_spec"]))
    classes = tuple(json.loads(metadata["classes"]))
    return SurfaceModel(classifier, spec, classes)
