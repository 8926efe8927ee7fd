"""The city database: selection, queries, object info, opening corners, terrain height.

The library API is :class:`cityar_store.city_store.CityStore`; errors are
:class:`cityar_store.errors.StoreError`.
"""
