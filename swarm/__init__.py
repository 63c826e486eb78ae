"""swarm-map: IAS-SS multi-robot exploration and rendezvous map merging."""
__version__ = "0.1.0"
