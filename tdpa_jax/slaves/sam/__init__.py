"""The Suspended Aerial Manipulator (thesis chapter 4) in MJX: the plant (``plant``), the whole-body
controller (``wbc``), the octarotor allocation (``thrust``), the SAM as the SE(3) loop's slave
(``teleop``) and its closed-loop tool-pose tracking (``simulate``, section 4.5)."""
