"""Purge an owner: every job, forest, trained model, claim and counter it has in the store.

For an operator (`interplay purge-owner`): a departed tenant's data goes in one command, whatever
state its jobs are in. A queued job's message stays on the queue and is dropped by the worker that
takes it (the job is missing); a running one's worker finds it gone at its next progress report.
"""

from __future__ import annotations

from typing import cast

import redis

from core import jobstore as js
from core import modelstore
from core.config import HASHED_OWNER, OWNER_NAME


def purge_owner(client: redis.Redis, owner: str) -> dict[str, int]:
    """Delete everything `owner` stores; how many jobs, forests and models went."""
    if not (OWNER_NAME.fullmatch(owner) or HASHED_OWNER.fullmatch(owner)):
        raise ValueError(f"{owner!r} is no owner id (a name of INTERPLAY_API_KEYS, or a key's hash)")
    purge_job = client.register_script(js.PURGE_JOB_SCRIPT)
    members = cast(list[bytes], client.zrange(js.index_key(owner), 0, -1))
    job_ids = {member.decode().split(":", 1)[1] for member in members}
    job_ids |= {job_id.decode() for job_id in cast(set[bytes], client.smembers(js.active_key(owner)))}
    for job_id in sorted(job_ids):
        purge_job(args=[job_id])
    forests = [forest_id.decode() for forest_id in cast(set[bytes], client.smembers(js.forests_key(owner)))]
    models = [name.decode() for name in cast(list[bytes], client.hkeys(modelstore.models_key(owner)))]
    with client.pipeline(transaction=False) as pipe:
        for forest_id in forests:
            pipe.unlink(js.forest_key(forest_id))
        for name in models:
            pipe.unlink(modelstore.checkpoint_key(owner, name))
        pipe.unlink(
            js.forests_key(owner),
            modelstore.models_key(owner),
            js.usage_key(owner),
            js.rate_key(owner),
            js.upload_rate_key(owner),
            js.active_key(owner),
            js.index_key(owner),
        )
        pipe.execute()
    # claims outlive nothing (they go with their job), but one of a job deleted before that rule
    claims = list(client.scan_iter(match=js.idempotency_key(owner, "*"), count=1000))
    if claims:
        client.unlink(*claims)
    return {"jobs": len(job_ids), "forests": len(forests), "models": len(models)}
