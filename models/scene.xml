<!--
  The scene every formation is attached to: sea floor, lights, cameras and
  the physics options. Hydrodynamics are applied from Python as external
  forces (docs/model.md §10), so MuJoCo's own fluid model and gravity are off.
  Vehicles are attached in code (auvform_mj/plant.py) with name prefixes.
-->
<mujoco model="auv_formation">
  <option timestep="0.001" integrator="Euler" density="0" viscosity="0" gravity="0 0 0">
    <flag contact="disable"/>
  </option>
  <visual>
    <headlight ambient="0.35 0.4 0.45" diffuse="0.5 0.55 0.6" specular="0.1 0.1 0.1"/>
    <map znear="0.01" zfar="400" fogstart="40" fogend="160"/>
    <quality shadowsize="0" offsamples="0"/>
    <rgba fog="0.02 0.18 0.28 1" haze="0.05 0.25 0.35 1"/>
    <global offwidth="1920" offheight="1080" fovy="45"/>
  </visual>
  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.08 0.35 0.5" rgb2="0.0 0.05 0.1" width="512" height="512"/>
    <texture name="sand" type="2d" builtin="checker" rgb1="0.55 0.5 0.38" rgb2="0.5 0.45 0.34" width="512" height="512" mark="edge" markrgb="0.42 0.4 0.3"/>
    <material name="seafloor" texture="sand" texrepeat="40 40" reflectance="0"/>
  </asset>
  <worldbody>
    <light name="sun" pos="0 0 40" dir="0 0 -1" directional="true" diffuse="0.6 0.65 0.7" castshadow="false"/>
    <geom name="seafloor" type="plane" size="400 400 0.1" pos="0 0 -4" material="seafloor" contype="0" conaffinity="0"/>
    <camera name="overview" pos="0 -30 30" xyaxes="1 0 0 0 0.707 0.707" mode="fixed"/>
  </worldbody>
</mujoco>
