"""``--id auto`` inside a compose container, on the case that failed in every container (issue
22): the system resolver answers the reverse lookup from /etc/hosts with the container id, so the
replica name has to come from Docker's DNS asked directly. A DNS server on 127.0.0.1 plays
Docker's embedded one (127.0.0.11)."""

from __future__ import annotations

import socket
import struct
import threading

import pytest

from lookout import replica


def _answer(query: bytes, names: list[str]) -> bytes:
    """A PTR response to ``query`` (the question copied, answers by compression pointer to it)."""
    qid = struct.unpack("!H", query[:2])[0]
    flags = 0x8180 if names else 0x8183  # NXDOMAIN when there is no name
    out = struct.pack("!HHHHHH", qid, flags, 1, len(names), 0, 0) + query[12:]
    for name in names:
        rdata = b"".join(bytes([len(p)]) + p.encode() for p in name.split(".")) + b"\0"
        out += struct.pack("!HHHIH", 0xC00C, 12, 1, 600, len(rdata)) + rdata
    return out


class FakeDockerDNS:
    def __init__(self, table: dict[str, list[str]]):
        self.table, self.asked = table, []
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        while not self.done.is_set():
            try:
                q, addr = self.sock.recvfrom(512)
            except TimeoutError:
                continue
            except OSError:
                return
            labels, off = [], 12
            while q[off]:
                labels.append(q[off + 1 : off + 1 + q[off]].decode())
                off += 1 + q[off]
            ip = ".".join(reversed(labels[:4]))
            self.asked.append(ip)
            self.sock.sendto(_answer(q, self.table.get(ip, [])), addr)

    def close(self) -> None:
        self.done.set()
        self.thread.join(5)
        self.sock.close()


@pytest.fixture
def dns(monkeypatch):
    servers = []

    def make(table):
        s = FakeDockerDNS(table)
        servers.append(s)
        monkeypatch.setattr(replica, "DNS_PORT", s.port)
        return s

    yield make
    for s in servers:
        s.close()


@pytest.fixture
def container(monkeypatch, tmp_path):
    """This process as compose's container 6af7683f96f1 at 127.18.0.3 (standing in for its compose
    network address; tests name loopback addresses only): /etc/hosts maps the address
    to the container id; resolv.conf names Docker's DNS (here on 127.0.0.1)."""
    monkeypatch.delenv(replica.ACTOR_ID_ENV, raising=False)
    monkeypatch.setattr(socket, "gethostname", lambda: "6af7683f96f1")
    monkeypatch.setattr(socket, "gethostbyname", lambda h: "127.18.0.3")
    monkeypatch.setattr(socket, "gethostbyaddr", lambda ip: ("6af7683f96f1", [], [ip]))  # hosts: files
    conf = tmp_path / "resolv.conf"
    conf.write_text("# written by docker\nnameserver 127.0.0.1\noptions ndots:0\n")
    monkeypatch.setattr(replica, "RESOLV_CONF", conf)
    return conf


@pytest.mark.timeout(30)
def test_id_auto_asks_dockers_dns_when_etc_hosts_answers_with_the_container_id(container, dns):
    server = dns({"127.18.0.3": ["lookout_actor_3.lookout_default"]})  # compose v1 naming
    assert replica.actor_id("auto") == 2
    assert server.asked == ["127.18.0.3"]


@pytest.mark.timeout(30)
def test_id_auto_compose_v2_names(container, dns):
    dns({"127.18.0.3": ["lookout-actor-1.lookout_default"]})
    assert replica.actor_id("auto") == 0


@pytest.mark.timeout(30)
def test_id_auto_without_a_replica_name_is_a_clear_error(container, dns):
    dns({})  # NXDOMAIN
    with pytest.raises(Exception, match="LOOKOUT_ACTOR_ID") as e:
        replica.actor_id("auto")
    assert "6af7683f96f1" in str(e.value)


@pytest.mark.timeout(30)
def test_id_auto_no_dns_answer_is_a_clear_error(container, monkeypatch):
    monkeypatch.setattr(replica, "DNS_TIMEOUT_S", 0.2)
    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    silent.bind(("127.0.0.1", 0))  # never answers
    monkeypatch.setattr(replica, "DNS_PORT", silent.getsockname()[1])
    try:
        with pytest.raises(Exception, match="set LOOKOUT_ACTOR_ID or pass --id K"):
            replica.actor_id("auto")
    finally:
        silent.close()


def test_env_var_wins_and_system_resolver_suffices_when_it_knows(container, monkeypatch):
    monkeypatch.setenv(replica.ACTOR_ID_ENV, "5")
    assert replica.actor_id("auto") == 5
    monkeypatch.delenv(replica.ACTOR_ID_ENV)
    monkeypatch.setattr(socket, "gethostbyaddr", lambda ip: ("lookout-actor-4.lookout_default", [], [ip]))
    assert replica.actor_id("auto") == 3  # no DNS asked (none runs)


def test_nameservers_and_answer_parsing(tmp_path):
    conf = tmp_path / "r"
    conf.write_text("nameserver 127.0.0.11\nnameserver ::1\nsearch x\n#nameserver 1.2.3.4\n")
    assert replica.nameservers(conf) == ["127.0.0.11"]
    q = replica._ptr_query("127.0.0.7", 77)
    assert replica.parse_ptr_answer(_answer(q, ["a_actor_2.net"]), 77) == ["a_actor_2.net"]
    assert replica.parse_ptr_answer(_answer(q, ["a_actor_2.net"]), 78) == []  # another query's id
    assert replica.parse_ptr_answer(_answer(q, []), 77) == []
    assert replica.parse_ptr_answer(b"\x00", 77) == []
