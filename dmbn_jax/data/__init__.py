"""Trajectory datasets: on-disk schema, atomic writer, validating reader, padding, splits."""

from dmbn_jax.data.padding import PaddedData, normalised_time, pad_episodes
from dmbn_jax.data.reader import Dataset, load_dataset
from dmbn_jax.data.schema import (
    SCHEMA_VERSION,
    ArrayFileError,
    ChecksumError,
    DatasetError,
    Episode,
    EpisodeError,
    IncompleteDatasetError,
    MissingFileError,
    SchemaError,
)
from dmbn_jax.data.splits import make_splits, validate_splits
from dmbn_jax.data.summary import format_summary, summarize
from dmbn_jax.data.synthetic import synthetic_episode, write_synthetic_dataset
from dmbn_jax.data.writer import DatasetWriter

__all__ = [
    "SCHEMA_VERSION",
    "ArrayFileError",
    "ChecksumError",
    "Dataset",
    "DatasetError",
    "DatasetWriter",
    "Episode",
    "EpisodeError",
    "IncompleteDatasetError",
    "MissingFileError",
    "PaddedData",
    "SchemaError",
    "format_summary",
    "load_dataset",
    "make_splits",
    "normalised_time",
    "pad_episodes",
    "summarize",
    "synthetic_episode",
    "validate_splits",
    "write_synthetic_dataset",
]
