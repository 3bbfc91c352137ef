"""Step: the reference model — the dataset's COLMAP model re-triangulated with the run's
local features at the known database poses (as hloc does for Aachen).

Two datasets need a model first: a generated one ships the recipe of its SIFT model
(built once into the dataset folder, like a released model), and an images-only scene
is reconstructed from its database images with the run's features (cached per features,
matcher and images).
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from ..config import ComponentConfig, canonical
from ..datasets.base import Dataset
from ..errors import InputFileError, NocvlError, UnknownNameError
from ..executors import Executor
from ..io.atomic import scratch_dir
from ..io.colmap import model_image_names, read_reconstruction, write_model
from ..io.text import read_pairs, write_pairs
from ..matching.base import unique_pairs
from ..retrieval.search import retrieval_pairs
from ..sfm.model import cached_model_usable
from ..sfm.reconstruct import (
    ReconstructionConfig,
    exhaustive_pairs,
    incremental_mapping,
    verify_pairs,
    write_database,
)
from ..sfm.triangulate import (
    TriangulationConfig,
    pose_pairs,
    reference_pairs,
    triangulate_reference,
)
from ..workspace import Workspace
from .base import StepResult
from .components import Component, LocalMatching, create, registry
from .descriptors import DescribeTask, extract_global_descriptors
from .features import extract_features, local_features
from .matches import local_matches, match_pairs

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class DatabasePairs(StepResult):
    """Where the re-triangulated model goes (``path``), and the database pairs to triangulate
    it from (None: the model is cached)."""

    pairs: tuple[tuple[str, str], ...] | None


@dataclass(frozen=True)
class BuiltModel(StepResult):
    """An images-only scene's model (``path``) and the dataset that uses it."""

    dataset: Dataset  # reference_model set, database cut to the images the model registered


def shipped_model(dataset: Dataset, executor: Executor | None = None) -> StepResult | None:
    """Step: build the model a generated dataset ships (:class:`~nocvl.datasets.base.ShippedModel`:
    SIFT + mutual NN over the generator's overlapping pairs, triangulated at the known poses)
    the first time, into ``dataset.reference_model`` in the dataset's own folder. None for a
    dataset that ships its model ready."""
    recipe = dataset.shipped_model
    output = Path(dataset.reference_model)
    if recipe is None:
        return None
    if cached_model_usable(output):
        return StepResult(output, 0, 1)
    poses = read_reconstruction(recipe.poses)
    pairs = read_pairs(recipe.pairs)
    listed = {name for pair in pairs for name in pair}
    pairs += pose_pairs(poses, 5, only={image.name for image in poses.images.values()} - listed)
    names = sorted(image.name for image in poses.images.values())
    with scratch_dir(output.parent, "nocvl-shipped-model-") as scratch:
        features, matches = scratch / "features.h5", scratch / "matches.h5"
        sift, mnn = ComponentConfig("sift"), ComponentConfig("mnn")
        extract_features(Component("features", sift), dataset.image_root, names, features, executor)
        match_pairs(Component("matcher", mnn), features, pairs, matches, executor)
        triangulate_reference(poses, dataset.image_root, features, matches, pairs, output, scratch=scratch)
    return StepResult(output, 1, 1)


def check_model_to_build(dataset: Dataset) -> None:
    """The retriever a scene file names for its reconstruction pairs must be a registered one:
    a file is data, it never makes nocvl import code (a ``module:attribute`` retriever is
    taken from the command line only)."""
    to_build = dataset.model_to_build
    if to_build is None or to_build.config.pairs != "retrieval":
        return
    try:
        registry("retrieval").target(to_build.config.retrieval)
    except UnknownNameError as error:
        raise InputFileError(
            to_build.described_in,
            None,
            f"[reconstruction] retrieval '{error.name}' is not a registered retriever",
            f"use one of {', '.join(error.valid)} (a module:attribute retriever is taken only from the command line)",
        ) from None


def reconstructed_model(
    dataset: Dataset, local: LocalMatching, workspace: Workspace, executor: Executor | None = None
) -> BuiltModel | None:
    """Step: an images-only scene's model (:class:`~nocvl.datasets.base.ModelToBuild`),
    reconstructed from its database images with the run's features and matcher; None for a
    dataset that has a model."""
    if dataset.model_to_build is None:
        return None
    check_model_to_build(dataset)
    config = dataset.model_to_build.config
    names = sorted(dataset.database)
    output = workspace.reconstruction([*local.identities, names, asdict(config)])
    computed = 0 if cached_model_usable(output) else 1
    if computed:
        if len(names) < config.min_model_size:
            raise NocvlError(
                f"{len(names)} database images under {dataset.image_root} are too few to "
                f"reconstruct (at least {config.min_model_size}). Fix: add mapping images"
            )
        features = local_features(names, dataset.image_root, local, workspace, executor).path
        pairs = (
            exhaustive_pairs(names)
            if config.pairs == "exhaustive"
            else similar_image_pairs(dataset.image_root, names, workspace, config, executor)
        )
        matches = match_pairs(local.matcher, features, pairs, local.matches_file(workspace), executor).path
        with scratch_dir(workspace.scratch, "nocvl-reconstruct-") as scratch:
            write_database(
                scratch / "database.db",
                dataset.image_root,
                names,
                features,
                matches,
                pairs,
                config.camera_mode,
            )
            write_pairs(scratch / "pairs.txt", pairs)
            verify_pairs(scratch / "database.db", scratch / "pairs.txt", config.seed)
            model = incremental_mapping(scratch / "database.db", dataset.image_root, scratch / "sfm", config)
            write_model(model, output)
        logger.info(
            "reconstruction: %d of %d images registered, %d points → %s",
            model.num_reg_images(),
            len(names),
            model.num_points3D(),
            output,
        )
    registered = tuple(model_image_names(output))  # images mapping left out cannot be matched to 3-D
    built = replace(dataset, reference_model=output, database=registered, model_to_build=None)
    return BuiltModel(output, computed, 1, dataset=built)


def similar_image_pairs(
    image_root: Path,
    names: list[str],
    workspace: Workspace,
    config: ReconstructionConfig,
    executor: Executor | None = None,
) -> list[tuple[str, str]]:
    """Each image with its ``num_pairs`` nearest other images by global descriptor, each
    unordered pair once: COLMAP's database holds one match list per image pair."""
    retrieval = ComponentConfig(config.retrieval)
    retriever = create("retrieval", retrieval)  # a scene file's name was checked: check_model_to_build
    retriever.prepare(image_root, names, workspace.root)
    path = workspace.global_descriptors(retriever.identity())
    task = DescribeTask(Component("retrieval", retrieval, retriever), image_root, names, workspace.root)
    extract_global_descriptors(task, image_root, names, path, executor)
    return unique_pairs(retrieval_pairs(names, names, path, path, config.num_pairs + 1))


def database_pairs(
    dataset: Dataset, local: LocalMatching, num_pairs: int, workspace: Workspace
) -> DatabasePairs:
    """Step: each database image with its ``num_pairs`` covisible images in the dataset's model
    (hloc's ``pairs_from_covisibility``), completed from the poses; none when the
    re-triangulated model is cached. The model is read for the pairs and dropped, so the
    matching that follows holds no model in memory."""
    recipe = ["covisibility+poses", num_pairs, canonical(TriangulationConfig()), str(dataset.reference_model)]
    output = workspace.reference_model(*local.identities, recipe)
    if cached_model_usable(output):
        return DatabasePairs(output, 0, 0, pairs=None)
    pairs = tuple(reference_pairs(read_reconstruction(dataset.reference_model), num_pairs))
    return DatabasePairs(output, len(pairs), len(pairs), pairs=pairs)


def database_matches(
    reference: DatabasePairs,
    features: StepResult,
    local: LocalMatching,
    workspace: Workspace,
    executor: Executor | None = None,
) -> StepResult | None:
    """Step: the matches of the database pairs; None when the re-triangulated model is cached."""
    if reference.pairs is None:
        return None
    return local_matches(reference.pairs, features, local, workspace, executor, "database matches")


def retriangulated_model(
    dataset: Dataset,
    reference: DatabasePairs,
    features: StepResult,
    local: LocalMatching,
    workspace: Workspace,
) -> StepResult:
    """Step: the dataset's model with new 3-D points triangulated from the matches of
    ``reference.pairs`` at the known poses, written to ``reference.path``."""
    if reference.pairs is None:
        return StepResult(reference.path, 0, 1)
    model = triangulate_reference(
        read_reconstruction(dataset.reference_model),
        dataset.image_root,
        features.path,
        local.matches_file(workspace),
        reference.pairs,
        reference.path,
        scratch=workspace.scratch,
    )
    logger.info("reference model: %d points", model.num_points3D())
    return StepResult(reference.path, 1, 1)
