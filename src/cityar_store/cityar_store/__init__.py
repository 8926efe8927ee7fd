"""The city database: selection, queries, object info, opening corners, terrain height."""
