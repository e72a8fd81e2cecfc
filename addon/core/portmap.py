"""Which port (and hub sensor id) feeds which site, checked before anything opens."""
import pickle
import zipfile

from ...model.base import skeleton
from ...model.base.errors import DualPoseError
from . import protocols


def bind(sites, ports, protocol, ids=None):
    """{port: sensors} for PortReader: a sensor index per port, or {hub id: index} on hub ports.

    sites: site names, in the model's order; ports: one per site (a single port for a hub
    carries them all); ids: hub sensor id per site (default 0, 1, 2... in site order).
    """
    proto = protocols.get(protocol)
    sites, ports = list(sites), [p for p in ports if p]
    unknown = [s for s in sites if s not in skeleton.SITE_SEGMENT]
    if unknown:
        raise DualPoseError(f"unknown site(s) {', '.join(unknown)}; sites are {', '.join(skeleton.SITE_SEGMENT)}")
    if len(set(sites)) != len(sites):
        raise DualPoseError(f"a site is listed twice in {','.join(sites)}")
    if not ports:
        raise DualPoseError(f"no port given: bind one with --port (or in the Live panel); {_hint()}")
    if not proto.per_port and len(ports) == 1:
        ports = ports * len(sites)
    if len(ports) != len(sites):
        raise DualPoseError(f"{len(ports)} port(s) for {len(sites)} sites ({', '.join(sites)}): "
                            f"{protocol} needs one port per site, given in site order")
    ids = list(range(len(sites))) if ids is None else list(ids)
    out, seen = {}, {}
    for k, (site, port, sid) in enumerate(zip(sites, ports, ids, strict=True)):
        key = port if proto.per_port else (port, sid)
        if key in seen:
            what = f"port {port}" if proto.per_port else f"port {port} sensor id {sid}"
            raise DualPoseError(f"{what} is bound to both {seen[key]} and {site}: "
                                + ("each sensor needs its own port" if proto.per_port
                                   else "give each sensor on a hub its own id"))
        seen[key] = site
        if proto.per_port:
            out[port] = k
        else:
            out.setdefault(port, {})[sid] = k
    return out


def _hint():
    from .devices.ports import LIST_HINT
    return LIST_HINT


class _Stub(dict):
    """Stands in for every class a checkpoint's pickle names: nothing is imported or run."""

    def __init__(self, *args, **kwargs):
        super().__init__()

    def __setstate__(self, state):
        pass

    def append(self, item):
        pass

    def extend(self, items):
        pass


class _SitesOnly(pickle.Unpickler):
    def find_class(self, module, name):
        return _Stub

    def persistent_load(self, pid):   # tensor storages: not read
        return None


def model_sites(path):
    """The sites a checkpoint was trained for, read before torch loads (a usage check needs
    them in a tenth of a second); None when the file cannot be read so (the full load names why)."""
    try:
        with zipfile.ZipFile(path) as archive:
            name = next(n for n in archive.namelist() if n.endswith("/data.pkl"))
            with archive.open(name) as f:
                ckpt = _SitesOnly(f).load()
        sites = ckpt["sites"]
    except Exception:   # not a torch zip, damaged, not a checkpoint: checkpoint.read says which
        return None
    if isinstance(sites, list) and sites and all(isinstance(x, str) for x in sites):
        return sites
    return None
