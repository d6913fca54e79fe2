"""The content-addressed artifact store and run ledgers (built in the [store] issue)."""
