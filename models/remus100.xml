<!--
  REMUS 100 as built: one propeller and a rudder (docs/actuation.md).
  Horizontal-plane subset of Prestero (MIT/WHOI thesis, 2001). Rigid body:
  m = 30.48 kg, I_z = 3.45 kg m^2 (this file); added mass, damping and the
  actuators' limits and dynamics in remus100.toml. Hull length 1.33 m,
  diameter 0.19 m; planar root as default_auv.xml.

  Actuators are site actuators; position and direction come from the sites:
  - "propeller": thrust along +x at the tail (x = -0.68 m);
  - "rudder": the lift of the rudder fins, along +y at Prestero's
    x_fin = -0.638 m (so that its moment arm gives N_uudr = x_fin Y_uudr);
    ctrl is the lift force in N, which remus100.toml's fin model computes
    from the rudder angle and the flow.
  For the fully actuated variant with a virtual sway thruster, see
  remus100_virtual_sway.xml.
-->
<mujoco model="remus100">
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
      <geom name="fin_top" class="visual" type="box" pos="-0.6 0 0.1" size="0.04 0.006 0.06" material="fin"/>
      <geom name="fin_bottom" class="visual" type="box" pos="-0.6 0 -0.1" size="0.04 0.006 0.06" material="fin"/>
      <geom name="fin_port" class="visual" type="box" pos="-0.6 0.1 0" size="0.04 0.06 0.006" material="fin"/>
      <geom name="fin_starboard" class="visual" type="box" pos="-0.6 -0.1 0" size="0.04 0.06 0.006" material="fin"/>
      <geom name="prop" class="visual" type="cylinder" fromto="-0.7 0 0 -0.66 0 0" size="0.05" material="fin"/>
      <site name="propeller" pos="-0.68 0 0" size="0.01"/>
      <site name="rudder" pos="-0.638 0 0" euler="0 0 90" size="0.01"/>
    </body>
  </worldbody>
  <actuator>
    <general name="propeller" site="propeller" gear="1 0 0 0 0 0"/>
    <general name="rudder" site="rudder" gear="1 0 0 0 0 0"/>
  </actuator>
</mujoco>
