"""``signscale serve``: long-running deployments against a Prefect server.

* ``scheduled-build`` — the bulk build over a configured image root on a cron (or interval)
  schedule; it processes new images only (the build resumes: committed inputs are skipped,
  and those whose listing stamp is unchanged are not even read), then refreshes the run's
  dashboard (``<out>/dashboard``).
* ``retrain-on-annotations`` — the retraining flow over an annotation set; it trains only when
  the annotation content hash differs from the promoted model's.

Needs a real Prefect server (ephemeral mode never runs schedules)::

    .venv/bin/prefect server start --host 127.0.0.1 --port 4200 &
    export PREFECT_API_URL=http://127.0.0.1:4200/api
    signscale serve --images /data/photos --out /data/assets --annotations /data/annotations
"""

from __future__ import annotations

import os
from datetime import timedelta

from prefect import flow, serve as prefect_serve


@flow(name="scheduled-build")
def scheduled_build_flow(images: str, out: str, camera: str | None = None, model: str | None = None,
                         workers: int = 2, keep_changed: bool = False) -> dict:
    """One scheduled bulk build (new images only, and those done with other settings, such as
    a newly promoted model, unless ``keep_changed``), then the dashboard of that run folder
    (``<out>/dashboard/index.html``; for a URL ``out``, of its local staging folder, which holds
    the same tables: ``<staging>/dashboard/index.html``, logged)."""
    from prefect import get_run_logger

    from flows.build_assets import build_flow
    from flows.dashboard import dashboard_flow
    from signscale.build.inputs import is_url, local_path
    from signscale.build.remote import RemoteRun

    report = build_flow(images=images, out=out, camera=camera, model=model, workers=workers,
                        keep_changed=keep_changed)
    run_dir = str(RemoteRun(out).local.root) if is_url(out) else str(local_path(out))
    site = os.path.join(run_dir, "dashboard")
    dashboard_flow(out=site, runs=[run_dir], datasets=[], registry=model)
    get_run_logger().info("dashboard: %s", os.path.join(site, "index.html"))
    return report


def deployments(images: str, out: str, annotations: str | None = None, cron: str | None = "0 2 * * *",
                retrain_cron: str | None = "0 3 * * *", interval_s: float | None = None,
                registry: str | None = None) -> list:
    """The deployments ``serve`` runs (``interval_s`` overrides the crons, e.g. for tests)."""
    from prefect.client.schemas.objects import ConcurrencyLimitConfig, ConcurrencyLimitStrategy

    sched = {"interval": timedelta(seconds=interval_s)} if interval_s else {"cron": cron}
    # one run of each deployment at a time: a run due while the previous one is still going is
    # cancelled (the next schedule picks up whatever is new), instead of piling up runs that
    # would fail on the run folder's lock or compete for the cores
    one = ConcurrencyLimitConfig(limit=1, collision_strategy=ConcurrencyLimitStrategy.CANCEL_NEW)
    deps = [scheduled_build_flow.to_deployment(name="scheduled-build", parameters={"images": images, "out": out},
                                               concurrency_limit=one, **sched)]
    if annotations:
        from flows.retrain import retrain_flow

        from signscale.build.inputs import is_url

        if registry is None and is_url(out):
            raise ValueError(f"retraining keeps its model registry in a local folder, under --out; {out} is a "
                             "URL: serve the retraining with a local --out (or give a registry folder)")
        rsched = {"interval": timedelta(seconds=interval_s)} if interval_s else {"cron": retrain_cron}
        reg = registry or os.path.join(out, "models")
        deps.append(retrain_flow.to_deployment(name="retrain-on-annotations",
                                               parameters={"annotations": annotations, "registry": reg},
                                               concurrency_limit=one, **rsched))
    return deps


def serve(images: str, out: str, annotations: str | None = None, cron: str = "0 2 * * *",
          retrain_cron: str = "0 3 * * *", interval_s: float | None = None) -> None:
    """Serve the deployments until interrupted. Requires ``PREFECT_API_URL`` to point at a server."""
    if not os.environ.get("PREFECT_API_URL"):
        raise RuntimeError("signscale serve needs a Prefect server: start `prefect server start --host 127.0.0.1` "
                           "and set PREFECT_API_URL=http://127.0.0.1:4200/api")
    prefect_serve(*deployments(images, out, annotations, cron, retrain_cron, interval_s))
