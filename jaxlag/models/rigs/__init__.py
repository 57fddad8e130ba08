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
``staubli``   ``staubli_tx40()`` (URDF via                ``load`` (``.npz`` or the folder of the original
              :mod:`jaxlag.bodies`, FIGAROH's drive)      CSVs), ``motor_to_joint``, ``preprocess``
                                                          (FIGAROH's protocol), ``read_figaroh_parameters``
                                                          (``TX40_bp_5.csv``), ``APRIORI``
``dfki_urdf`` ``dfki_urdf()`` (the DFKI authors' URDF      ``urdf_path``, ``from_hand_parameters`` (the
              via :mod:`jaxlag.bodies`, the rig's drive)  hand-written model's values as URDF parameters)
============  ==========================================  =====================================================

Every loader reads the project's shipped copy (``data/``, or ``$JAXLAG_DATA``) by default and any other
record of its kind from a path.
"""

from . import dfki, dfki_urdf, multiarm, silverbox, staubli

__all__ = ["dfki", "dfki_urdf", "multiarm", "silverbox", "staubli"]
