"""The Zenoh rendezvous router that every service of one run connects to."""
