"""The running appliance: camera -> pipeline -> PLC, plus diagnostics.

Read in this order:

- ``compose.py``: every plugin the service runs (catalogue, camera, PLC link, pipeline), resolved
  from the configuration before the service is built;
- ``lifetime.py``: ``Service``, ``startup()`` / ``main_loop()`` / ``shutdown()``;
- ``request_path.py``: ``RequestPath``, one request (or continuous update) from arrival to result;
- ``health.py``: ``HealthWatcher``, READY from model and camera, the pipeline probe, the systemd
  watchdog and status line;
- ``landmark_model.py``: loading, closing and reloading (SIGHUP) the model;
- ``state.py`` and ``pipeline_worker.py``: the state the parts share, and the one thread the
  pipeline runs in.
"""

from appliance.service.compose import Parts, build_pipeline, compose
from appliance.service.lifetime import Service
from appliance.service.request_path import HINT_MAX_AGE_S, RequestPath, ResultObserver

__all__ = ["HINT_MAX_AGE_S", "Parts", "RequestPath", "ResultObserver", "Service", "build_pipeline", "compose"]
