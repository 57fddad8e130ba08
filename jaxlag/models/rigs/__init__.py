"""The real rigs: each module holds a model factory, the loaders of its measured records and the
published values. The factories are also :mod:`jaxlag.models` entries (``jaxlag.models.multiarm(2)``),
the loaders also ``jaxlag.models.load_*``.

============  ==========================================  =====================================================
module        factory                                     records and published values
============  ==========================================  =====================================================
``dfki``      ``dfki_double_pendulum(coulomb_slope=100)``  ``load_run`` (any ``trajectory.csv``), ``RUNS``,
                                                          ``read_trajectory``, ``load_parameters`` and
                                                          ``read_model_parameters`` (the authors'
                                                          ``model_parameters.yml``), ``PUBLISHED``,
                                                          ``base_parameters``
``multiarm``  ``multiarm(n_arms)``                        ``load_segments``, ``PUBLISHED``, ``identifiable``
``silverbox`` ``silverbox()``                             ``load`` (``.npz`` or the original ``.csv``),
                                                          ``FS``, ``SPLIT``
============  ==========================================  =====================================================

Every loader reads the project's shipped copy (``data/``, or ``$JAXLAG_DATA``) by default and any other
record of its kind from a path.
"""

from . import dfki, multiarm, silverbox

__all__ = ["dfki", "multiarm", "silverbox"]
