"""What the API (`service/`) and the worker (`worker/`) share: settings, the job store (every Redis key),
lifecycle operations, the result store, problem kinds, the job metrics writer/reader and the job manifest.

Nothing here imports FastAPI, `service` or `worker`: both stand on this package, never on each other.
"""
