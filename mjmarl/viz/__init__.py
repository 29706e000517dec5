"""Headless review: frames (:mod:`.render`), MP4 video (:mod:`.video`), Rerun
recordings of episodes (:mod:`.rerun_rec`) and training curves (:mod:`.metrics`),
and :func:`.record.record`, which plays a policy into them.  Renderers read the
task's visual data (:mod:`mjmarl.tasks.visual`); no task imports this package."""
