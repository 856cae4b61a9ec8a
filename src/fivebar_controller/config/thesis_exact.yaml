# The thesis' control law exactly (App. C): the thesis' gains, derivative of the error, no
# filter, no anti-windup, a step to the target. An override file: load it after
# pid_controller.yaml (or alone: every other parameter keeps its default) to reproduce the
# thesis' runs. (The integral limit's default, finite, never binds in such a run.)
/**:
  ros__parameters:
    kp: 0.06
    ki: 0.04
    kd: 0.01
    derivative_on: error
    derivative_filter_tau: 0.0
    anti_windup: none
    approach: step
