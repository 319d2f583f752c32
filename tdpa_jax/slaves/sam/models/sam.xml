<!--
  The DLR Suspended Aerial Manipulator (SAM) as the free-flying omnidirectional manipulator of
  thesis section 4.4.1: 13 generalized coordinates.

  Coordinates (qpos = qvel order):
    0-2  base_rx, base_ry, base_rz  hinges about the platform's x, y, z axes at the platform origin,
                                    applied in this order (intrinsic x-y-z rotations)
    3-5  base_tx, base_ty, base_tz  slides along the platform's (rotated) x, y, z axes
    6-12 lwr_a1 .. lwr_a7           the KUKA LWR IV joints
  The world frame has z up; at q = 0 the platform frame coincides with the world frame and the arm
  hangs below the platform (its base z axis points down, -z of the world), straight (a singular pose:
  use the keyframe "home" for a bent, well-conditioned start).

  Sources:
  - Kinematics: KUKA LWR IV DH parameters d = 0.3105, 0, 0.400, 0, 0.390, 0, 0.078 m, a = 0, joint axes
    alternating z, y, z, y, z, y, z in the zero pose (the published LWR IV / LWR 4+ convention, e.g.
    Bischoff et al., "The KUKA-DLR Lightweight Robot arm", ISR 2010, and the DLR LWR III design).
  - Joint ranges +-170 deg (joints 1, 3, 5, 7) and +-120 deg (2, 4, 6); torque limits 176, 176, 100,
    100, 100, 38, 38 N m; speed limits 110, 110, 128, 128, 204, 184, 184 deg/s: KUKA LWR 4+ data sheet.
  - Arm mass: about 16 kg in total (data sheet). Per-link masses, centres of mass and inertias are NOMINAL:
    KUKA publishes none; the split 2.7, 2.7, 2.7, 2.7, 1.7, 1.6, 0.3 kg keeps the published total (with
    the base flange counted in the platform), centres of mass halfway along each link, inertias of solid
    cylinders of radius 6 cm (4 cm for link 7) of the link's length.
  - Armature (reflected rotor inertia) NOMINAL: 1.0 kg m^2 for joints 1-4 and 0.6 kg m^2 for 5-7, the
    order of 160:1 harmonic drives on rotors of about 4e-5 and 2.3e-5 kg m^2. It matters for the 1 kHz
    loop: the Cartesian damping K_D of Table 4.1 acts explicitly (on the measured twist), which is stable
    only while dt * max eig(Lambda_x^-1 K_D) < 2; with these values it is 0.93 at "home" (with 0.5/0.2 it
    was 2.5 and the loop diverged). Joint damping NOMINAL 0.2 N m s/rad.
  - Platform (octarotor with cable winches): NOMINAL 40 kg with the inertia of a 1.0 x 1.0 x 0.4 m box;
    no public mass breakdown of the SAM exists.
  Contacts are disabled (an aerial robot in free space); geoms are visual only (no mass, no contact).
  This file is the whole-body controller's model. The MuJoCo plant (tdpa_jax/slaves/sam/physics.py)
  is built from it: the six base motors replaced by the eight rotors (site actuators, [0, u_max]), a
  payload body at the tool, and, where a study asks, the cables, a wall and a contact sphere on the tool.
-->
<mujoco model="sam">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="0.001" integrator="Euler" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>

  <default>
    <geom contype="0" conaffinity="0" group="1" rgba="0.8 0.5 0.1 1"/>
    <joint damping="0.2"/>
    <default class="base">
      <joint damping="0" armature="0" limited="false"/>
    </default>
    <default class="lwr_big">
      <joint armature="1.0"/>
    </default>
    <default class="lwr_small">
      <joint armature="0.6"/>
    </default>
  </default>

  <worldbody>
    <body name="platform" pos="0 0 0">
      <joint name="base_rx" class="base" type="hinge" axis="1 0 0"/>
      <joint name="base_ry" class="base" type="hinge" axis="0 1 0"/>
      <joint name="base_rz" class="base" type="hinge" axis="0 0 1"/>
      <joint name="base_tx" class="base" type="slide" axis="1 0 0"/>
      <joint name="base_ty" class="base" type="slide" axis="0 1 0"/>
      <joint name="base_tz" class="base" type="slide" axis="0 0 1"/>
      <!-- nominal: 40 kg, box 1.0 x 1.0 x 0.4 m: Ixx = Iyy = 40 (1.0^2 + 0.4^2) / 12, Izz = 40 (1 + 1) / 12 -->
      <inertial pos="0 0 0" mass="40" diaginertia="3.867 3.867 6.667"/>
      <geom type="box" size="0.5 0.5 0.2" rgba="0.3 0.3 0.35 0.5"/>
      <site name="platform" pos="0 0 0" size="0.02"/>
      <!-- the arm base, 0.25 m below the platform origin, z axis pointing down -->
      <body name="lwr_link1" pos="0 0 -0.25" euler="3.14159265358979 0 0">
        <joint name="lwr_a1" class="lwr_big" axis="0 0 1" range="-2.96706 2.96706"/>
        <inertial pos="0 0 0.155" mass="2.7" diaginertia="0.02405 0.02405 0.00486"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.3105" size="0.06"/>
        <body name="lwr_link2" pos="0 0 0.3105">
          <joint name="lwr_a2" class="lwr_big" axis="0 1 0" range="-2.0944 2.0944"/>
          <inertial pos="0 0 0.05" mass="2.7" diaginertia="0.00468 0.00468 0.00486"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.1" size="0.06"/>
          <body name="lwr_link3" pos="0 0 0">
            <joint name="lwr_a3" class="lwr_big" axis="0 0 1" range="-2.96706 2.96706"/>
            <inertial pos="0 0 0.2" mass="2.7" diaginertia="0.03843 0.03843 0.00486"/>
            <geom type="capsule" fromto="0 0 0.1 0 0 0.4" size="0.06"/>
            <body name="lwr_link4" pos="0 0 0.4">
              <joint name="lwr_a4" class="lwr_big" axis="0 -1 0" range="-2.0944 2.0944"/>
              <inertial pos="0 0 0.05" mass="2.7" diaginertia="0.00468 0.00468 0.00486"/>
              <geom type="capsule" fromto="0 0 0 0 0 0.1" size="0.06"/>
              <body name="lwr_link5" pos="0 0 0">
                <joint name="lwr_a5" class="lwr_small" axis="0 0 1" range="-2.96706 2.96706"/>
                <inertial pos="0 0 0.195" mass="1.7" diaginertia="0.02308 0.02308 0.00306"/>
                <geom type="capsule" fromto="0 0 0.1 0 0 0.39" size="0.05"/>
                <body name="lwr_link6" pos="0 0 0.39">
                  <joint name="lwr_a6" class="lwr_small" axis="0 1 0" range="-2.0944 2.0944"/>
                  <inertial pos="0 0 0.02" mass="1.6" diaginertia="0.00229 0.00229 0.00288"/>
                  <geom type="capsule" fromto="0 0 0 0 0 0.04" size="0.05"/>
                  <body name="lwr_link7" pos="0 0 0">
                    <joint name="lwr_a7" class="lwr_small" axis="0 0 1" range="-2.96706 2.96706"/>
                    <inertial pos="0 0 0.04" mass="0.3" diaginertia="0.00028 0.00028 0.00024"/>
                    <geom type="cylinder" fromto="0 0 0.04 0 0 0.078" size="0.04"/>
                    <!-- tool (end-effector) frame at the flange, z along the last joint axis -->
                    <site name="tool" pos="0 0 0.078" size="0.015"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- joint torques (the whole-body controller commands all 13 generalized forces; the base
         wrench is realised by the octarotor, see the thrust allocation) -->
    <motor name="base_rx" joint="base_rx"/>
    <motor name="base_ry" joint="base_ry"/>
    <motor name="base_rz" joint="base_rz"/>
    <motor name="base_tx" joint="base_tx"/>
    <motor name="base_ty" joint="base_ty"/>
    <motor name="base_tz" joint="base_tz"/>
    <motor name="lwr_a1" joint="lwr_a1" ctrlrange="-176 176"/>
    <motor name="lwr_a2" joint="lwr_a2" ctrlrange="-176 176"/>
    <motor name="lwr_a3" joint="lwr_a3" ctrlrange="-100 100"/>
    <motor name="lwr_a4" joint="lwr_a4" ctrlrange="-100 100"/>
    <motor name="lwr_a5" joint="lwr_a5" ctrlrange="-100 100"/>
    <motor name="lwr_a6" joint="lwr_a6" ctrlrange="-38 38"/>
    <motor name="lwr_a7" joint="lwr_a7" ctrlrange="-38 38"/>
  </actuator>

  <keyframe>
    <!-- bent elbow, away from the straight-arm singularity -->
    <key name="home" qpos="0 0 0 0 0 0  0 0.6 0 -1.4 0 0.8 0"/>
  </keyframe>
</mujoco>
