"""JSON-schema-constrained decoding for local causal LMs: a flat object schema becomes a regular expression of its
canonical serialisation, and generation may only emit tokens that keep the text a prefix of a match.

Supported schemas: ``{"type": "object", "properties": {...}, "required": [...]}`` whose properties are enums,
booleans, numbers, integers or strings (``maxLength``); the keys appear in ``required`` order with the separators
``", "`` and ``": "`` (``json.dumps(..., separators=(", ", ": "))``). Anything else raises
:class:`UnsupportedSchema` (a server then answers HTTP 400, and a client in ``json_schema: auto`` mode asks
without the schema). Numeric ranges are not encoded in the expression: the answer's parser checks them.
"""

from __future__ import annotations

import json
import re

NUMBER = r"-?(0|[1-9][0-9]{0,8})(\.[0-9]{1,6})?"
INTEGER = r"-?(0|[1-9][0-9]{0,8})"
MAX_STRING = 200


class UnsupportedSchema(ValueError):
    """The schema is not a flat object of enums, booleans, numbers, integers and strings."""


def _value(key: str, prop: dict) -> str:
    if "enum" in prop:
        return "(" + "|".join(re.escape(json.dumps(v)) for v in prop["enum"]) + ")"
    kind = prop.get("type")
    if kind == "boolean":
        return "(true|false)"
    if kind == "number":
        return NUMBER
    if kind == "integer":
        return INTEGER
    if kind == "string":
        return '"[^"\\\\\\n]{0,%d}"' % int(prop.get("maxLength", MAX_STRING))
    raise UnsupportedSchema(f"constrained decoding: property {key!r} has an unsupported schema {prop}")


def schema_pattern(schema: dict) -> str:
    """The regular expression of the canonical serialisation of objects of ``schema``."""
    if not isinstance(schema, dict) or schema.get("type") != "object" or "properties" not in schema:
        raise UnsupportedSchema("constrained decoding needs an object schema with properties")
    props = schema["properties"]
    keys = list(schema.get("required") or props)
    if set(keys) != set(props):
        raise UnsupportedSchema("constrained decoding needs every property to be required")
    return r"\{" + ", ".join(re.escape(json.dumps(k)) + ": " + _value(k, props[k]) for k in keys) + r"\}"


class PrefixConstraint:
    """``prefix_allowed_tokens_fn`` for ``transformers`` ``generate``: the tokens that keep the generated text a
    prefix of a match of ``pattern`` (end-of-sequence once it is a full match; only it if nothing else fits).

    Args:
        tokenizer: the model's tokenizer; pattern: from :func:`schema_pattern`; n_prompt: prompt length [tokens].
    """

    def __init__(self, tokenizer, pattern: str, n_prompt: int):
        import regex

        self.pattern = regex.compile(pattern)
        self.n_prompt = int(n_prompt)
        self.tokenizer = tokenizer
        self.eos = tokenizer.eos_token_id
        special = set(tokenizer.all_special_ids)
        vocab = len(tokenizer)
        self.pieces = [(i, tokenizer.decode([i])) for i in range(vocab) if i not in special]

    def __call__(self, batch_id: int, input_ids) -> list[int]:
        text = self.tokenizer.decode(input_ids[self.n_prompt:], skip_special_tokens=True)
        if self.pattern.fullmatch(text):
            return [self.eos]
        allowed = [i for i, piece in self.pieces if self.pattern.fullmatch(text + piece, partial=True)]
        return allowed or [self.eos]
