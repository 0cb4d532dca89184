"""The zentrack contract: configuration and message schemas as msgspec Structs.

Nothing here imports numpy, Zenoh or any service: every other part of
zentrack imports this package, and it imports none of them.
"""
