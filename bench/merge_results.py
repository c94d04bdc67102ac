#!/usr/bin/env python3
"""Merge flat benchmark-result JSON objects (name -> number) into one file.

Usage:
    merge_results.py OUT IN1 [IN2 ...]

OUT's existing content (if OUT exists) is kept; each input is applied in order,
so later inputs override earlier ones and OUT's old values.  Every value must
be a finite JSON number (booleans, strings, nested objects are rejected).  OUT
is written atomically as sorted, indented JSON.

Importable: ``load_flat``, ``merge``, ``write_flat``, ``merge_files``.
"""

import json
import math
import os
import sys
import tempfile


class ResultsError(ValueError):
    """A results file is not a flat JSON object of finite numbers."""


def validate_flat(obj, source="<object>"):
    """Return obj if it is a dict str -> finite number, else raise ResultsError."""
    if not isinstance(obj, dict):
        raise ResultsError(f"{source}: top level must be a JSON object")
    for key, value in obj.items():
        if not isinstance(key, str):
            raise ResultsError(f"{source}: key {key!r} is not a string")
        is_number = isinstance(value, (int, float)) and not isinstance(value, bool)
        if not is_number or not math.isfinite(value):
            raise ResultsError(f"{source}: value of {key!r} is not a finite number: {value!r}")
    return obj


def load_flat(path):
    """Read and validate one flat results file."""
    with open(path, encoding="utf-8") as handle:
        try:
            obj = json.load(handle)
        except json.JSONDecodeError as err:
            raise ResultsError(f"{path}: invalid JSON: {err}") from err
    return validate_flat(obj, path)


def merge(objects):
    """Merge flat dicts in order; later ones override earlier ones."""
    merged = {}
    for obj in objects:
        merged.update(validate_flat(obj))
    return merged


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_flat(path, obj):
    """Write a validated flat dict as sorted, indented JSON (atomic replace)."""
    text = json.dumps(validate_flat(obj, path), sort_keys=True, indent=2, allow_nan=False) + "\n"
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".merge_results.", dir=directory)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(text)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp creates 0600; use normal file permissions
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def merge_files(out_path, in_paths):
    """Merge the files in_paths into out_path (keeping out_path's content); return the result."""
    objects = [load_flat(out_path)] if os.path.exists(out_path) else []
    objects += [load_flat(path) for path in in_paths]
    merged = merge(objects)
    write_flat(out_path, merged)
    return merged


def main(argv=None):
    args = sys.argv[1:] if argv is None else list(argv)
    if len(args) < 2 or args[0] in ("-h", "--help"):
        print(__doc__.strip(), file=sys.stderr)
        return 2
    try:
        merged = merge_files(args[0], args[1:])
    except (OSError, ResultsError) as err:
        print(f"merge_results: {err}", file=sys.stderr)
        return 1
    print(f"merge_results: wrote {len(merged)} entries to {args[0]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
