"""The embedded Cogment model registry: the v2 ``ModelRegistrySP`` API that ``cogment`` 2.10 speaks.

Run it with ``mtasp services model_registry --port 9002 --archive_dir DIR``; drive it with the
SDK (``await context.get_model_registry_v2(cogment.Endpoint("grpc://127.0.0.1:9002"))``). It is a
drop-in for ``cogment services model_registry``; docs/model-registry-notes.md lists where
it differs.

Architecture (one process, one asyncio event loop)::

    gRPC (server.py)        ModelRegistrySP servicer: protobuf <-> dataclasses, errors -> status codes
      |
    ModelRegistry           models, live versions, numbering, watchers; one lock per model
    (registry.py)
      |            \\
    Archive         VersionCache      (storage.py)
    files under     LRU of version data, --cache_max_items entries;
    --archive_dir   each model's latest published version is pinned

- *Archived* ("stored") versions are written to disk before the reply, and are cached.
- *Published* versions live only in the cache: they are gone once evicted or after a
  restart. The latest published version of a model is never evicted, so the version that
  ``VersionUpdate`` announces can always be fetched (``track_latest_model`` relies on it).
- Version numbers start at 1 and are never reused for a model, even across restarts.

Storage layout on disk::

    <archive_dir>/
      <model_id>/                  one folder per model (ids are validated: validation.py)
        model.json                 {"format": 1, "model_id", "user_data", "last_version_number"}
        v000000001.data            an archived version's data (its raw bytes)
        v000000001.json            its info: {"format": 1, "version_number", "creation_timestamp"
                                   (ns), "data_hash" (base64 SHA-256), "data_size", "user_data"}
      .trash-<model_id>-<random>/  a deleted model being removed (swept at start-up)

Every file is replaced atomically (temporary file, fsync, rename, fsync of the folder);
a version's info file is written after its data and commits it. At start-up the registry
removes temporary files, trash and data files without an info file; a version whose data
file is missing or of the wrong size is skipped with an error in the log, and archived data
whose hash no longer matches is refused with DATA_LOSS when read.
"""
