<!--
  REMUS 100 hull WITH A VIRTUAL SWAY THRUSTER (fully actuated, ideal actuation):
  the real vehicle has a propeller and a rudder (remus100.xml). Kept so that
  the paper's fully actuated laws can fly a REMUS-sized hull (five_circle).
  REMUS 100, horizontal-plane subset (Prestero, MIT thesis 2001).
  Rigid body: m = 30.48 kg, I_z = 3.45 kg m^2 (this file); added mass and
  damping in remus100_virtual_sway.toml. Its sway added mass (35.5 kg) exceeds its rigid
  mass, the case that breaks lagged added-mass schemes (docs/model.md §10).
  Hull: length 1.33 m, diameter 0.19 m. Same planar root and actuators as
  default_auv.xml.
-->
<mujoco model="remus100_virtual_sway">
  <asset>
    <material name="hull" rgba="0.95 0.95 0.9 1" specular="0.5" shininess="0.6"/>
    <material name="band" rgba="0.9 0.35 0.1 1"/>
    <material name="fin" rgba="0.12 0.12 0.14 1"/>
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
      <inertial pos="0 0 0" mass="30.48" diaginertia="0.177 3.45 3.45"/>
      <geom name="body" class="visual" type="cylinder" fromto="-0.38 0 0 0.45 0 0" size="0.095" material="hull"/>
      <geom name="band" class="visual" type="cylinder" fromto="0.30 0 0 0.38 0 0" size="0.097" material="band"/>
      <geom name="nose" class="visual" type="ellipsoid" pos="0.45 0 0" size="0.2 0.095 0.095" material="hull"/>
      <geom name="tail" class="visual" type="ellipsoid" pos="-0.38 0 0" size="0.3 0.095 0.095" material="hull"/>
      <geom name="fin_top" class="visual" type="box" pos="-0.55 0 0.1" size="0.05 0.006 0.06" material="fin"/>
      <geom name="fin_bottom" class="visual" type="box" pos="-0.55 0 -0.1" size="0.05 0.006 0.06" material="fin"/>
      <geom name="fin_port" class="visual" type="box" pos="-0.55 0.1 0" size="0.05 0.06 0.006" material="fin"/>
      <geom name="fin_starboard" class="visual" type="box" pos="-0.55 -0.1 0" size="0.05 0.06 0.006" material="fin"/>
      <geom name="prop" class="visual" type="cylinder" fromto="-0.7 0 0 -0.66 0 0" size="0.05" material="fin"/>
      <site name="thrust" pos="0 0 0" size="0.01"/>
    </body>
  </worldbody>
  <actuator>
    <general name="surge" site="thrust" gear="1 0 0 0 0 0"/>
    <general name="sway" site="thrust" gear="0 1 0 0 0 0"/>
    <general name="yaw" site="thrust" gear="0 0 0 0 0 1"/>
  </actuator>
</mujoco>
