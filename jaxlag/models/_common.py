"""What every model factory shares: the check of its keyword arguments against its parameters."""

from __future__ import annotations

from collections.abc import Mapping


def parameters(
    model: str,
    defaults: Mapping[str, float],
    overrides: Mapping[str, float],
    *,
    options: tuple[str, ...] = (),
    notes: Mapping[str, str] | None = None,
) -> dict[str, float]:
    """The model's parameter values: ``defaults`` with ``overrides`` applied, every override checked.

    Args:
        model: the factory call, as the message names it (e.g. ``"cart_pendulum()"``, ``"multiarm(n_arms=2)"``).
        defaults: every parameter of the model with its default value (this fixes the valid names).
        overrides: the keyword arguments the factory received for its parameters.
        options: the factory's other keyword arguments (named in the message as valid too).
        notes: for names that look like parameters but are not, the reason (added to the message).

    Returns:
        A new dict with the keys of ``defaults``, in their order.

    Raises:
        TypeError: an override names no parameter of the model (as Python does for an unexpected
            keyword); the message lists the unknown names and the valid ones.

    Example:
        >>> parameters("duffing()", {"m": 1.0, "k": 2.0}, {"k": 3.0})
        {'m': 1.0, 'k': 3.0}
        >>> try:
        ...     parameters("duffing()", {"m": 1.0, "k": 2.0}, {"kk": 3.0})
        ... except TypeError as e:
        ...     print(e)
        duffing() got unknown parameter name(s) ['kk']; its parameters are ['m', 'k']
    """
    unknown = [k for k in overrides if k not in defaults]
    if unknown:
        valid = f"its parameters are {list(defaults)}" + (f" and its options {list(options)}" if options else "")
        why = "".join(f"; {k}: {notes[k]}" for k in unknown if notes and k in notes)
        raise TypeError(f"{model} got unknown parameter name(s) {unknown}; {valid}{why}")
    return {**defaults, **overrides}
