"""The content-addressed artifact store and run ledgers.

- :mod:`store.address`: canonical encodings, sha256 addresses, validation.
- :mod:`store.payload`: zarr 3 payload groups and their digest.
- :mod:`store.roots`: local directory or fsspec URL roots, atomic publication.
- :mod:`store.artifacts`: :class:`~store.artifacts.Store` (verified get, put,
  get-or-build, quarantine, counters) and :func:`~store.artifacts.open_store`.
- :mod:`store.parts`: part artifacts (compiled solids) and generic robot records.
- :mod:`store.cache`: :class:`~store.cache.StoreCache`, the core's compile cache
  (``legbots_core.cache.CompileCache``); ``StoreCache(store).compile_solid`` fits
  any ``compile_fn`` hook with the signature of ``legbots_core.solid.compile_solid``.
- :mod:`store.ledger`: append-only run ledgers with checkpoints.
- :mod:`store.ledger_chain`: the digest chain sealing every ledger record, and its check.
- :mod:`store.maintenance`: info, verify/repair, gc.
- :mod:`store.recording`: trajectory recordings as zarr groups (from the [sim] work).

The root is, in order: an explicit argument (the CLI's ``--store``), the
``LEGBOTS_STORE`` environment variable, or ``$XDG_CACHE_HOME/legbots/store``
(``~/.cache/legbots/store``). fsspec storage options for URL roots come from
``LEGBOTS_STORE_OPTIONS`` (JSON).
"""
