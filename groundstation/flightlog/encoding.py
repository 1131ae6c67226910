"""Messages of the flight log as bytes: compact JSON, NaN as ``null``, checked against schemas.

:func:`encode_message` is what the recorder writes for every message (numpy
arrays and scalars, dataclasses, sets and paths are converted; NaN and inf
become ``null``, which JSON and Foxglove accept). :func:`validate_message`
checks one message against its channel's jsonschema and names the offending
field; it costs far more than the encoding, so the recorder only calls it when
asked to.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.flightlog.errors import MessageValidationError
from groundstation.flightlog.schema import ChannelSpec

__all__ = ["encode_json", "encode_message", "validate_message"]


def _json_default(obj: Any) -> Any:
    # Called by the encoder only for what JSON does not know: keep the common
    # numpy cases first, they are the ones the control loop produces.
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
    if isinstance(obj, set | frozenset):
        return sorted(obj)
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot encode {type(obj).__name__} as JSON")


_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False, default=_json_default)

#: Compact JSON text of a JSON-able value (numpy converted); NaN/inf raise ``ValueError``.
encode_json = _ENCODER.encode


def _finite(obj: Any) -> Any:
    """A copy of ``obj`` with NaN/inf replaced by ``None`` (slow path, rare)."""
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.ndarray):
        return _finite(obj.tolist())
    if isinstance(obj, Mapping):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return _finite(_json_default(obj))
    return obj


def encode_message(topic: str, message: Mapping[str, Any]) -> bytes:
    """JSON bytes of ``message`` as the recorder writes them.

    Raises
    ------
    MessageValidationError
        When ``message`` is not a mapping or holds something JSON cannot encode.
    """
    if not isinstance(message, Mapping):
        raise MessageValidationError(
            topic, "", f"expected a JSON object (dict), got {type(message).__name__}"
        )
    try:
        return encode_json(message).encode()
    except ValueError:
        # NaN or inf somewhere: JSON has no such numbers, Foxglove would reject them.
        try:
            return encode_json(_finite(message)).encode()
        except (TypeError, ValueError) as exc:
            raise MessageValidationError(topic, "", str(exc)) from exc
    except TypeError as exc:
        raise MessageValidationError(topic, "", str(exc)) from exc


def _field_path(path: Iterable[Any]) -> str:
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


@functools.cache
def _validator(schema_json: str) -> Any:
    import jsonschema  # only needed when validating

    schema = json.loads(schema_json)
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema)


def validate_message(spec: ChannelSpec, data: bytes | bytearray | Mapping[str, Any]) -> None:
    """Check one message (JSON bytes as written, or a dict) against its channel's schema.

    Raises
    ------
    MessageValidationError
        Naming the topic and the offending field.
    """
    import jsonschema

    doc = json.loads(data) if isinstance(data, bytes | bytearray) else data
    validator = _validator(json.dumps(spec.schema, sort_keys=True))
    error = jsonschema.exceptions.best_match(validator.iter_errors(doc))
    if error is None:
        return
    path = list(error.absolute_path)
    if error.validator == "required":
        # "'position' is a required property": name the missing field itself.
        match = re.match(r"'([^']+)'", error.message)
        if match:
            path.append(match.group(1))
    raise MessageValidationError(spec.topic, _field_path(path), error.message)
