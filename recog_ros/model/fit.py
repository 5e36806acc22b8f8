"""
Whether a model can stand in for another, or read a set of samples: one rule, worded once.

Models meet in several places: the no-map model of a map model, a replacement that live
adaptation swaps in, a site model resumed at start-up, a model the bench times beside another.
Each place is a :class:`Role` naming the fields that must agree with the reference model (and,
for the no-map model, the variants it may be); :func:`fit_problem` compares them and words
every mismatch the same way. Samples fit a model when they hold at least its Th history frames
and exactly its Tf future frames (:func:`samples_problem`).
"""
from __future__ import annotations

from dataclasses import dataclass

from ..common.errors import RecogError

#: the fields a role may hold fixed, as the messages name them
FIELDS = {"variant": "variant", "th": "Th", "tf": "Tf", "modes": "K"}


@dataclass(frozen=True)
class Role:
    """What a model stands in for, which of ``FIELDS`` it must share, which variants it may be."""

    what: str
    same: tuple[str, ...]
    variants: tuple[str, ...] | None = None


NO_MAP_MODEL = Role("the no-map model", ("th", "tf"), variants=("GR", "R"))
REPLACEMENT = Role("a replacement model", ("variant", "th", "tf"))
SITE_MODEL = Role("the site model", ("variant", "th", "tf", "modes"))
COMPARED = Role("a compared model", ("th", "tf"))


class ModelMismatch(RecogError, ValueError):
    """A model that does not fit the role it was given (one line naming both models)."""


def describe(config, fields=tuple(FIELDS)) -> str:
    """Name a model by the chosen fields: ``GH Th=30 Tf=50 K=6`` (the variant first, bare)."""
    parts = [config.variant] if "variant" in fields else []
    parts += [f"{FIELDS[name]}={getattr(config, name)}" for name in fields if name != "variant"]
    return " ".join(parts)


def fit_problem(role: Role, candidate, reference, reference_name: str = "the main model"
                ) -> str | None:
    """Say why ``candidate`` (a ModelConfig) cannot take ``role`` beside ``reference``, or None."""
    wrong = [name for name in role.same if getattr(candidate, name) != getattr(reference, name)]
    bad_variant = role.variants is not None and candidate.variant not in role.variants
    if not wrong and not bad_variant:
        return None
    needs = []
    if bad_variant:
        needs.append(f"a {' or '.join(role.variants)} model")
    if wrong:
        needs.append(f"of the same {', '.join(FIELDS[name] for name in wrong)} as "
                     f"{reference_name}")
    shown = ("variant",) + tuple(name for name in FIELDS if name in role.same
                                 and name != "variant")
    return (f"{role.what} must be {' '.join(needs)}: it is {describe(candidate, shown)}, "
            f"{reference_name} {describe(reference, shown)}")


def check_fit(role: Role, candidate, reference, reference_name: str = "the main model") -> None:
    """Raise ModelMismatch with :func:`fit_problem`'s line where the model does not fit."""
    problem = fit_problem(role, candidate, reference, reference_name)
    if problem is not None:
        raise ModelMismatch(problem)


def samples_problem(config, th: int, tf: int) -> str | None:
    """Say why samples of ``th`` / ``tf`` frames cannot be read by the model, or None."""
    if th >= config.th and tf == config.tf:
        return None
    return (f"samples have Th={th}, Tf={tf}; the model reads Th={config.th} history frames and "
            f"predicts Tf={config.tf} (`recog dataset --th {config.th} --tf {config.tf}` makes "
            "such samples)")


def check_samples(config, th: int, tf: int, where) -> None:
    """Raise ModelMismatch naming ``where`` when samples of ``th`` / ``tf`` do not fit."""
    problem = samples_problem(config, th, tf)
    if problem is not None:
        raise ModelMismatch(f"{where}: {problem}")
