"""Job ids and the job store's key ownership."""

from __future__ import annotations

import string

from jobs.store import JOB_ID_RE, new_job_id


def test_job_ids_start_alphanumeric_and_keep_their_entropy():
    ids = [new_job_id() for _ in range(5000)]
    assert len(set(ids)) == len(ids)
    alnum = set(string.ascii_letters + string.digits)
    assert all(i[0] in alnum for i in ids)  # never "-abc": a command line would read it as an option
    assert all(JOB_ID_RE.match(i) and len(i) == 25 for i in ids)
    # the 24 characters after the first are token_urlsafe(18): 144 random bits; all 64 symbols occur
    assert len({c for i in ids for c in i[1:]}) == 64
    assert len({i[0] for i in ids}) == 62
