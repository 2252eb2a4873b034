"""The physical system: the robot and its bar row as MJCF, and the models read from it.

Bottom to top: :mod:`~brachx.robot.config` (``RobotConfig``, validated),
:mod:`~brachx.robot.hand` (the 16-DOF hand), :mod:`~brachx.robot.mjcf` (the full 38-DOF
model generated from the config), :mod:`~brachx.robot.swing_model` (the 2-DOF swing model
derived from the MJCF), :mod:`~brachx.robot.acrobot` (the simplified model, paper Eq. 1, with
parameters read from the swing model), :mod:`~brachx.robot.servo` (joint servo laws),
:mod:`~brachx.robot.perturb` (perturbed robots), :mod:`~brachx.robot.batch` (batches of
robots as one ``mjx.Model``) and :mod:`~brachx.robot.sim` (stepping MuJoCo C and MJX).
"""
