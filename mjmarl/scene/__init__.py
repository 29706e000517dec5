"""Scene building below the tasks: the walled arena and solver options
(:mod:`.arena`) and the robot and drone models attached to it (:mod:`.robots`),
as ``mujoco.MjSpec`` builders over ``assets/*.xml``."""
