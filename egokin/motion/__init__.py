"""Motion data: readers, writers and validators for take datasets."""

from egokin.motion.authors import ACTIONS
from egokin.motion.authors import AuthorsDataset
from egokin.motion.authors import read_authors_dataset
from egokin.motion.authors import validate_take
from egokin.motion.authors import write_authors_dataset

__all__ = [
    "ACTIONS",
    "AuthorsDataset",
    "read_authors_dataset",
    "validate_take",
    "write_authors_dataset",
]
