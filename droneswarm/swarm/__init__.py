"""The swarm: the supervisor (adapters in, world models out) and the Swarm handle that
starts or connects a fleet, records it, waits until it is ready, uploads and flies."""
