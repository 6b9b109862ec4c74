"""What the numerical commands share: reading JSON inputs, the region dataset, a progress bar."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from roadload_cli.parsing import CliError


def read_json(path: str, what: str) -> Any:
    """Return the JSON content of ``path``; a missing or bad file is a `CliError` (``what``)."""
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CliError(f"{what} {path}: no such file") from None
    except IsADirectoryError:
        raise CliError(f"{what} {path}: is a directory") from None
    except json.JSONDecodeError as exc:
        raise CliError(f"{what} {path}: not valid JSON ({exc.msg}, line {exc.lineno})") from None
    except UnicodeDecodeError:
        raise CliError(f"{what} {path}: not a text file") from None


def load_dataset(args: argparse.Namespace) -> Any:
    """Return the `roadload.RegionDataset` of ``--dataset FILE [--region NAME]`` or ``--region``."""
    from roadload import RegionDataset, reference_region

    if args.dataset:
        doc = read_json(args.dataset, "dataset")
        if not isinstance(doc, dict):
            raise CliError(f"dataset {args.dataset}: expected a JSON object")
        # Either one region's object, or a whole reference-layout file with "regions".
        if "regions" in doc:
            regions = doc["regions"]
            name = args.region or (next(iter(regions)) if len(regions) == 1 else None)
            if name is None or name not in regions:
                raise CliError(
                    f"dataset {args.dataset}: choose --region among {', '.join(regions)}"
                )
            return RegionDataset.from_dict(name, regions[name], source=str(args.dataset))
        name = args.region or str(doc.get("name", Path(args.dataset).stem))
        return RegionDataset.from_dict(name, doc, source=str(args.dataset))
    if not args.region:
        raise CliError("give --region A|B (or --dataset FILE)")
    return reference_region(args.region)


def progress_bar(
    total: int, quiet: bool, unit: str
) -> tuple[Callable[[int], None], Callable[[], None]]:
    """Return ``(update, close)`` of a tqdm bar on stderr (nothing when quiet or not a terminal)."""
    from tqdm import tqdm

    # disable=None: a bar on a terminal, nothing in pipes and CI logs.
    bar = tqdm(
        total=total, unit=unit, disable=True if quiet else None, file=sys.stderr, smoothing=0.1
    )
    return bar.update, bar.close
