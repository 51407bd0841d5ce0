"""Securing a deployment: certificates and identities (mutual TLS) and the router's
default-deny ACL. Pure: makes files and dicts; the router and sessions load them."""

from .certs import CertError, check_tls_files, client_config, make_certs, router_config
from .identities import IDENTITIES, SERVICES, TOOLS, Grants, acl, grants, shared_ros_names

__all__ = [
    "CertError",
    "check_tls_files",
    "client_config",
    "make_certs",
    "router_config",
    "IDENTITIES",
    "SERVICES",
    "TOOLS",
    "Grants",
    "acl",
    "grants",
    "shared_ros_names",
]
