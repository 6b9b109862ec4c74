"""Study files under the data directory: chunk arrays, each variant's result.json, study.json.

Paths are relative to the data directory (rows hold them, so the directory can move). Chunks
are written with the campaigns' chunk format (`roadload_service.campaigns.storage`, durable
through `roadload_service.jobs.files.write_durably`); a chunk's path follows from its variant
and chunk index, so no row names it: a unit's ``finished_at`` says it is stored.
"""

from __future__ import annotations

STUDY_DIR = "studies"


def study_dir(study_id: int) -> str:
    """Return the study's directory, relative to the data directory."""
    return f"{STUDY_DIR}/{study_id}"


def chunk_relpath(study_id: int, variant: int, chunk_index: int) -> str:
    """Return the relative path of one chunk of one simulating variant."""
    return f"{study_dir(study_id)}/variants/{variant}/chunks/{chunk_index:05d}.npz"


def variant_result_relpath(study_id: int, variant: int) -> str:
    """Return the relative path of a variant's result.json."""
    return f"{study_dir(study_id)}/variants/{variant}/result.json"


def study_relpath(study_id: int) -> str:
    """Return the relative path of the study's study.json."""
    return f"{study_dir(study_id)}/study.json"
