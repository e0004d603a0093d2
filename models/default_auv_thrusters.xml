<!--
  Default planar AUV (docs/model.md §3) with four vectored horizontal thrusters
  (docs/actuation.md): the hull, mass and inertia of default_auv.xml; the
  thrusters' limits and dynamics in default_auv_thrusters.toml.

  Thrusters are site actuators (ctrl = thrust in N along the site's x axis),
  at (+-0.55, +-0.22) m, each at 45 deg to the hull axis (a vectored layout):
        t_fl (0.55, 0.22) -> -45 deg     t_fr (0.55, -0.22) -> +45 deg
        t_rl (-0.55, 0.22) -> +45 deg    t_rr (-0.55, -0.22) -> -45 deg
  The allocation matrix is read from the compiled model (site positions and
  orientations), never typed a second time.
-->
<mujoco model="default_auv_thrusters">
  <asset>
    <material name="hull" rgba="0.95 0.75 0.15 1" specular="0.4" shininess="0.5"/>
    <material name="fin" rgba="0.15 0.15 0.18 1"/>
    <material name="nose" rgba="0.85 0.85 0.88 1" specular="0.5"/>
  </asset>
  <default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1" density="0" mass="0"/>
    </default>
  </default>
  <worldbody>
    <body name="hull">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <inertial pos="0 0 0" mass="185" diaginertia="3 60 60"/>
      <geom name="body" class="visual" type="cylinder" fromto="-0.75 0 0 0.65 0 0" size="0.19" material="hull"/>
      <geom name="nose" class="visual" type="ellipsoid" pos="0.65 0 0" size="0.35 0.19 0.19" material="nose"/>
      <geom name="tail" class="visual" type="ellipsoid" pos="-0.75 0 0" size="0.45 0.19 0.19" material="hull"/>
      <geom name="fin_top" class="visual" type="box" pos="-1.0 0 0.2" size="0.12 0.012 0.13" material="fin"/>
      <geom name="fin_bottom" class="visual" type="box" pos="-1.0 0 -0.2" size="0.12 0.012 0.13" material="fin"/>
      <geom name="fin_port" class="visual" type="box" pos="-1.0 0.2 0" size="0.12 0.13 0.012" material="fin"/>
      <geom name="fin_starboard" class="visual" type="box" pos="-1.0 -0.2 0" size="0.12 0.13 0.012" material="fin"/>
      <geom name="shroud" class="visual" type="cylinder" fromto="-1.26 0 0 -1.16 0 0" size="0.1" material="fin"/>
      <geom name="mast" class="visual" type="box" pos="0.25 0 0.22" size="0.08 0.015 0.05" material="fin"/>
      <site name="t_fl" pos="0.55 0.22 0" euler="0 0 -45" size="0.02"/>
      <site name="t_fr" pos="0.55 -0.22 0" euler="0 0 45" size="0.02"/>
      <site name="t_rl" pos="-0.55 0.22 0" euler="0 0 45" size="0.02"/>
      <site name="t_rr" pos="-0.55 -0.22 0" euler="0 0 -45" size="0.02"/>
      <geom name="pod_fl" class="visual" type="cylinder" pos="0.55 0.22 0" euler="0 90 -45" size="0.05 0.06" material="fin"/>
      <geom name="pod_fr" class="visual" type="cylinder" pos="0.55 -0.22 0" euler="0 90 45" size="0.05 0.06" material="fin"/>
      <geom name="pod_rl" class="visual" type="cylinder" pos="-0.55 0.22 0" euler="0 90 45" size="0.05 0.06" material="fin"/>
      <geom name="pod_rr" class="visual" type="cylinder" pos="-0.55 -0.22 0" euler="0 90 -45" size="0.05 0.06" material="fin"/>
    </body>
  </worldbody>
  <actuator>
    <general name="t_fl" site="t_fl" gear="1 0 0 0 0 0"/>
    <general name="t_fr" site="t_fr" gear="1 0 0 0 0 0"/>
    <general name="t_rl" site="t_rl" gear="1 0 0 0 0 0"/>
    <general name="t_rr" site="t_rr" gear="1 0 0 0 0 0"/>
  </actuator>
</mujoco>
