//! The socket option `std` does not offer.

use std::io;
use std::net::UdpSocket;
use std::os::fd::AsRawFd as _;

use thiserror::Error;

/// A socket option could not be set.
#[derive(Debug, Error)]
#[error("cannot set the receive buffer of a socket to {bytes} bytes: {source}")]
pub struct SocketOptionError {
    pub bytes: usize,
    pub source: io::Error,
}

/// Asks for a receive buffer of `bytes` (`SO_RCVBUF`; Linux doubles it for its bookkeeping and
/// caps it at `net.core.rmem_max`).
pub fn set_receive_buffer(socket: &UdpSocket, bytes: usize) -> Result<(), SocketOptionError> {
    let value = libc::c_int::try_from(bytes).unwrap_or(libc::c_int::MAX);
    // SAFETY: setsockopt on an open socket, reading a c_int through a pointer and size that
    // describe it.
    let rc = unsafe {
        libc::setsockopt(
            socket.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_RCVBUF,
            (&raw const value).cast(),
            size_of::<libc::c_int>() as libc::socklen_t,
        )
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(SocketOptionError {
            bytes,
            source: io::Error::last_os_error(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn receive_buffer(socket: &UdpSocket) -> libc::c_int {
        let mut value: libc::c_int = 0;
        let mut len = size_of::<libc::c_int>() as libc::socklen_t;
        // SAFETY: getsockopt on an open socket, writing a c_int through a pointer and size
        // that describe it.
        let rc = unsafe {
            libc::getsockopt(
                socket.as_raw_fd(),
                libc::SOL_SOCKET,
                libc::SO_RCVBUF,
                (&raw mut value).cast(),
                &mut len,
            )
        };
        assert_eq!(rc, 0);
        value
    }

    #[test]
    fn the_buffer_grows() {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        let small = 4096;
        set_receive_buffer(&socket, small).unwrap();
        let before = receive_buffer(&socket);
        set_receive_buffer(&socket, 64 * 1024).unwrap();
        assert!(receive_buffer(&socket) > before);
    }
}
