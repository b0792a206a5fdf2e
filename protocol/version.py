"""The wire schema version. Bump it when any message changes incompatibly."""

SCHEMA_VERSION = 1
