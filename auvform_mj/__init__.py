"""auvform_mj: fixed-time, disturbance-observer-based AUV formation control in MuJoCo.

Layout, one module per concept:

- :mod:`primitives`: ``sig``, the fast gain ``N``, switching exponents, rotations;
- :mod:`hydrodynamics`: the planar AUV model (eqs. 10-13);
- :mod:`reference`: leader path and APF follower offsets (eqs. 3-9);
- :mod:`observer`: fixed-time disturbance observer (eqs. 20-29);
- :mod:`controller`: nonsingular fast fixed-time sliding-mode control (eqs. 32-37);
- :mod:`bounds`: fixed-time bounds (eqs. 24, 38, 39);
- :mod:`scenario`: TOML scenarios, validation, defaults;
- :mod:`plant`: the MuJoCo door (model assembly, exact hydrodynamic forcing);
- :mod:`simulation`: the closed loop;
- :mod:`metrics`, :mod:`runfolder`: outputs; :mod:`cli`: the ``auvform`` command.
"""

__version__ = "0.1.0"
