"""The simulation core: the closed loop and its parts.

vehicle (:mod:`.jsbsim_vehicle`, the aircraft as data in :mod:`.airframe`),
sensors (:mod:`.sensors`), estimation (:mod:`.estimator`, :mod:`.smoother`),
control (:mod:`.control`), the MAVLink link (:mod:`.mavlink_adapter`,
:mod:`.mavlink_link`, :mod:`.tlog`, :mod:`.gcs`, :mod:`.fc_node`), the loop
(:mod:`.loop`, the roles in :mod:`.types`), evaluation (:mod:`.evaluation`),
truth feedback (:mod:`.truth_feedback`) and the composition of a production
run (:mod:`.flight`). Imports only ``planner``, ``tuning`` and ``aircraft``
(tests/test_layers.py).
"""
