<!--
  Default planar AUV (docs/model.md §3): the parameter set most used across the planar
  AUV formation-control literature, m11 = 215 kg, m22 = 265 kg, m33 = 80 kg m^2.

  Only the totals enter the dynamics. This file holds the rigid-body part
  (m = 185 kg in surge and sway, I_z = 60 kg m^2 about the yaw hinge);
  default_auv.toml beside it holds the added mass (30, 80, 20) and damping.

  Root: slide x, slide y, hinge yaw (planar, centre of mass on the hinge axis).
  Actuators: body-frame surge force, sway force and yaw moment through the
  site "thrust" (ctrl = [tau_u, tau_v, tau_r] in N, N, N m).
  The hull geoms carry no mass (the inertial element is explicit) and no contacts in
  this file; the plant makes them collide with the other vehicles' hulls
  (auvform_mj.sim.plant.enable_hull_contacts, docs/model.md §10).
-->
<mujoco model="default_auv">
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
      <site name="thrust" pos="0 0 0" size="0.02"/>
    </body>
  </worldbody>
  <actuator>
    <general name="surge" site="thrust" gear="1 0 0 0 0 0"/>
    <general name="sway" site="thrust" gear="0 1 0 0 0 0"/>
    <general name="yaw" site="thrust" gear="0 0 0 0 0 1"/>
  </actuator>
</mujoco>
