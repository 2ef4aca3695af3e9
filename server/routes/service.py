"""Health, metrics and stream statistics."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse, Response

from server import cluster
from server.service import ServiceDep
from server.stream import STATS

router = APIRouter()


@router.head("/healthz", include_in_schema=False)
async def healthz_head():
    return Response(status_code=200)


@router.get("/healthz", tags=["service"])
async def healthz(s: ServiceDep):
    """The database's, the broker's and the workers' status: 503 when one cannot be used."""
    status, body = await cluster.health(s)
    return JSONResponse(body, status_code=status)


@router.get("/metrics", tags=["service"], response_class=Response)
async def metrics(s: ServiceDep):
    """Prometheus text format: turns, turn seconds, queue depth, viewers, errors by kind."""
    return Response(await cluster.metrics_text(s), media_type="text/plain; version=0.0.4; charset=utf-8")


@router.get("/api/stats", tags=["service"])
async def stats(s: ServiceDep):
    """Server time spent per streamed frame, over the frames streamed so far; next spins
    computed ahead (`prefetch`: started, used by a spin, dropped unused)."""
    return {"stream": STATS.summary(), "prefetch": {"enabled": s.prefetch.enabled, **s.prefetch.stats}}
