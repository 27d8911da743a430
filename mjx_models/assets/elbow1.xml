<!-- elbow1: 1-DoF elbow exoskeleton, human forearm strapped to it by a compliant cuff.
     Units: m, kg, s, rad. z up; the upper arm hangs vertically, flexion lifts the forearm forward (+x).
     Python str.format fills the braced fields from the config. -->
<mujoco model="elbow1">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast">
    <flag contact="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0" density="0"/>
  </default>
  <worldbody>
    <camera name="overview" pos="0.9 -0.9 0.3" mode="targetbody" target="exo_link"/>
    <light pos="0.5 -1.5 2" dir="-0.2 0.6 -1"/>
    <geom name="upper_arm" type="capsule" fromto="0 0 0.3 0 0 0" size="0.04" rgba="0.9 0.75 0.65 1"/>
    <body name="exo_link">
      <joint name="elbow" axis="0 -1 0" range="{range_lo} {range_hi}" armature="{armature}"
             damping="{viscous}"/>
      <inertial pos="0 0 -{link_com}" mass="{link_mass}" diaginertia="{link_icom} {link_icom} 0.0005"/>
      <geom type="box" size="0.015 0.03 0.16" pos="0 0.05 -0.16" rgba="0.2 0.4 0.8 1"/>
      <site name="payload_site" pos="0 0 -{payload_r}"/>
      <body name="payload" pos="0 0 -{payload_r}">
        <inertial pos="0 0 0" mass="{payload_mass}" diaginertia="1e-6 1e-6 1e-6"/>
        <geom type="sphere" size="0.03" rgba="0.3 0.3 0.3 1"/>
      </body>
    </body>
    <body name="forearm">
      <joint name="human_elbow" axis="0 -1 0" range="0 150" damping="{human_damping}"/>
      <inertial pos="0 0 -{fa_com}" mass="{fa_mass}" diaginertia="{fa_icom} {fa_icom} 0.001"/>
      <geom type="capsule" fromto="0 0 0 0 0 -0.27" size="0.035" rgba="0.9 0.75 0.65 1"/>
    </body>
  </worldbody>
  <tendon>
    <fixed name="cuff" stiffness="{cuff_k}" damping="{cuff_d}" springlength="0">
      <joint joint="human_elbow" coef="1"/>
      <joint joint="elbow" coef="-1"/>
    </fixed>
  </tendon>
  <actuator>
    <motor name="motor" joint="elbow" gear="{kt_gear}"/>
  </actuator>
  <sensor>
    <jointpos name="encoder" joint="elbow"/>
    <jointvel name="velocity" joint="elbow"/>
    <jointpos name="human_angle" joint="human_elbow"/>
    <jointvel name="human_velocity" joint="human_elbow"/>
    <tendonpos name="cuff_deflection" tendon="cuff"/>
    <tendonvel name="cuff_deflection_rate" tendon="cuff"/>
  </sensor>
</mujoco>
