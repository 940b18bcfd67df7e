"""Episodes driven through the LeRobot plugins: recording and evaluation.

* :mod:`~hclm_lerobot.rollout.recorder`: scripted-expert episodes (the ``hclm_expert`` teleoperator
  on the ``hclm_dual_sim`` robot) into a dual-frame LeRobotDataset (``hclm-record``);
* :mod:`~hclm_lerobot.rollout.evaluation`: N seeded closed-loop trials of the expert or an
  ``hclm_diffusion`` policy with asynchronous inference (``hclm-eval``).

This layer sits above the plugins it drives (robots, teleoperators, envs, policies); nothing below
imports it. The submodules are imported where they are used (they pull in torch and LeRobot).
"""
