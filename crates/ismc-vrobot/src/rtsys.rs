//! The Linux system calls of the real-time runner ([`crate::realtime`]), each behind a safe
//! function: the monotonic clock and absolute sleeps, fd duplication and flags, the pty
//! input flush, and the optional real-time scheduling and memory locking.
//!
//! This is the only module of the crate with `unsafe` code; every block says why it is sound.
#![allow(unsafe_code)]

use std::io;
use std::os::fd::{AsRawFd, BorrowedFd, FromRawFd, OwnedFd, RawFd};

const NS_PER_S: i64 = 1_000_000_000;

/// Now on `CLOCK_MONOTONIC` [ns] (the clock of Python's `time.monotonic_ns`).
pub fn monotonic_ns() -> i64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec that outlives the call; CLOCK_MONOTONIC is
    // always supported on Linux, so the call cannot fail (and on failure `ts` stays zero).
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    // time_t and c_long are i64 on 64-bit Linux, narrower elsewhere
    #[allow(clippy::unnecessary_cast)]
    let ns = ts.tv_sec as i64 * NS_PER_S + ts.tv_nsec as i64;
    ns
}

/// Sleep until `CLOCK_MONOTONIC` reads at least `t_ns` [ns] (`clock_nanosleep` with
/// `TIMER_ABSTIME`, resumed after signals; returns at once for a time already passed).
pub fn sleep_until_ns(t_ns: i64) {
    let t = t_ns.max(0);
    let ts = libc::timespec {
        tv_sec: (t / NS_PER_S) as libc::time_t,
        tv_nsec: (t % NS_PER_S) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec (0 <= tv_nsec < 1e9) that outlives the call; the
        // remainder pointer may be null with TIMER_ABSTIME.
        let r = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        // an absolute sleep interrupted by a signal is resumed with the same deadline
        if r != libc::EINTR {
            return;
        }
    }
}

/// A new fd (close-on-exec) for the open file `fd` refers to, owned by the caller: the
/// runner keeps the pty open through its own fds, whatever the caller does with its own.
///
/// # Errors
/// `EBADF` if `fd` is not an open fd, or the errors of `fcntl(F_DUPFD_CLOEXEC)`.
pub fn dup_fd(fd: RawFd) -> io::Result<OwnedFd> {
    // SAFETY: fcntl(F_DUPFD_CLOEXEC) takes any int; for one that is not an open fd it fails
    // with EBADF and touches nothing.
    let new = unsafe { libc::fcntl(fd, libc::F_DUPFD_CLOEXEC, 0) };
    if new < 0 {
        return Err(io::Error::last_os_error());
    }
    // SAFETY: `new` was just returned by fcntl as a fresh open fd that nothing else owns, so
    // the OwnedFd is its only owner and closes it exactly once.
    Ok(unsafe { OwnedFd::from_raw_fd(new) })
}

/// Set `O_NONBLOCK` on `fd`.
///
/// # Errors
/// Those of `fcntl(F_GETFL/F_SETFL)`.
pub fn set_nonblocking(fd: BorrowedFd<'_>) -> io::Result<()> {
    let raw = fd.as_raw_fd();
    // SAFETY: `raw` is open for the call (borrowed); F_GETFL only reads the file status flags.
    let flags = unsafe { libc::fcntl(raw, libc::F_GETFL) };
    if flags < 0 {
        return Err(io::Error::last_os_error());
    }
    // SAFETY: as above; F_SETFL with the flags just read plus O_NONBLOCK changes only the
    // file's blocking mode.
    if unsafe { libc::fcntl(raw, libc::F_SETFL, flags | libc::O_NONBLOCK) } < 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(())
}

/// Drop the bytes queued in a terminal's input (`tcflush(fd, TCIFLUSH)`): on a pty's follower,
/// what the master wrote and no client has read.
///
/// # Errors
/// Those of `tcflush` (`ENOTTY` for an fd that is not a terminal).
pub fn flush_terminal_input(fd: BorrowedFd<'_>) -> io::Result<()> {
    // SAFETY: the fd is open for the call (borrowed); tcflush takes no pointers.
    if unsafe { libc::tcflush(fd.as_raw_fd(), libc::TCIFLUSH) } < 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(())
}

/// Put the calling thread under `SCHED_FIFO` at `priority` (1..=99).
///
/// # Errors
/// `EPERM` without the privilege (`CAP_SYS_NICE` or an `RLIMIT_RTPRIO`), `EINVAL` for a
/// priority out of range.
pub fn set_fifo_priority(priority: i32) -> io::Result<()> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: pthread_self() is the calling thread, alive for the call; `param` is a valid
    // sched_param that outlives it.
    let r = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if r != 0 {
        return Err(io::Error::from_raw_os_error(r));
    }
    Ok(())
}

/// Lock the process's pages in memory, present and future (`mlockall(MCL_CURRENT |
/// MCL_FUTURE)`), so that the real-time thread takes no page faults.
///
/// # Errors
/// `EPERM`/`ENOMEM` without the privilege or over `RLIMIT_MEMLOCK`.
pub fn lock_memory() -> io::Result<()> {
    // SAFETY: mlockall takes only flags and changes no memory contents.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } < 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(())
}

/// Undo [`lock_memory`] (`munlockall`).
///
/// # Errors
/// Those of `munlockall` (none in practice).
pub fn unlock_memory() -> io::Result<()> {
    // SAFETY: munlockall takes no arguments and changes no memory contents.
    if unsafe { libc::munlockall() } < 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::fd::AsFd;

    #[test]
    fn the_clock_moves_on_and_absolute_sleeps_reach_their_deadline() {
        let t0 = monotonic_ns();
        sleep_until_ns(t0 + 2_000_000);
        assert!(monotonic_ns() >= t0 + 2_000_000);
        sleep_until_ns(t0); // in the past: returns at once
        sleep_until_ns(-5);
    }

    #[test]
    fn fds_are_duplicated_and_bad_ones_refused() {
        let f = std::fs::File::open("/dev/null").unwrap();
        let d = dup_fd(f.as_raw_fd()).unwrap();
        assert_ne!(d.as_raw_fd(), f.as_raw_fd());
        set_nonblocking(d.as_fd()).unwrap();
        assert_eq!(dup_fd(-1).unwrap_err().raw_os_error(), Some(libc::EBADF));
        // /dev/null is not a terminal
        let e = flush_terminal_input(d.as_fd()).unwrap_err();
        assert_eq!(e.raw_os_error(), Some(libc::ENOTTY));
    }
}
