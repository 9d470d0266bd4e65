"""procs.port_is_free: a port with a listener is taken; a port whose last connections linger in
TIME_WAIT (right after a run ends) is free, as the router itself can bind it again."""

import socket

from lookout.procs import port_is_free


def _time_wait_port() -> int:
    """A port on 127.0.0.1 with no listener left and a server-side connection in TIME_WAIT."""
    lst = socket.socket()
    lst.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    lst.bind(("127.0.0.1", 0))
    lst.listen(1)
    port = lst.getsockname()[1]
    cli = socket.create_connection(("127.0.0.1", port))
    srv, _ = lst.accept()
    srv.close()  # the side that closes first keeps the port in TIME_WAIT
    cli.recv(1)  # sees the FIN
    cli.close()
    lst.close()
    return port


def test_a_listening_port_is_taken():
    with socket.socket() as lst:
        lst.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        lst.bind(("127.0.0.1", 0))
        lst.listen(1)
        assert not port_is_free(f"tcp/127.0.0.1:{lst.getsockname()[1]}")


def test_a_port_in_time_wait_is_free():
    port = _time_wait_port()
    assert port_is_free(f"tcp/127.0.0.1:{port}")
    with socket.socket() as again:  # what the router does next
        again.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        again.bind(("127.0.0.1", port))
