"""Plants outside the library's own integrator (MuJoCo: the optional extra ``idapbc[mujoco]``)."""
