//! The viewer seats: at most [`limits::VIEWERS`] WebSocket viewers, of which at most
//! [`limits::TOKENLESS_VIEWERS`] without the control token, so that anyone who can reach the port
//! can watch but cannot lock the driver out: a token holder who finds every seat taken is given
//! the seat of the tokenless viewer that joined last, which is told why and closed.

use std::sync::{Arc, Mutex};

use tokio::sync::oneshot;

use super::session::limits;

/// One connected viewer's entry.
struct Entry {
    key: u64,
    token: bool,
    /// Fired to make the viewer give its seat up (a token holder needs it).
    evict: Option<oneshot::Sender<()>>,
}

/// Every viewer seat of the server.
#[derive(Default)]
pub struct Viewers {
    entries: Mutex<(u64, Vec<Entry>)>,
}

/// Why a viewer was not seated.
#[derive(Debug, PartialEq, Eq)]
pub enum Refusal {
    /// Every seat a tokenless viewer may take is taken.
    TokenlessFull,
    /// Every seat is taken by token holders.
    Full,
}

/// A seat held while a viewer is connected; given back when dropped.
pub struct Seat {
    viewers: Arc<Viewers>,
    key: u64,
    /// Resolves when the seat is taken away for a token holder.
    evicted: oneshot::Receiver<()>,
    /// Whether a tokenless viewer lost its seat to this one.
    pub took_from_tokenless: bool,
}

impl Viewers {
    /// A seat for a viewer with (`token`) or without the control token.
    pub fn take(self: &Arc<Self>, token: bool) -> Result<Seat, Refusal> {
        let mut guard = self.entries.lock().unwrap_or_else(|e| e.into_inner());
        let (next_key, entries) = &mut *guard;
        let tokenless = entries.iter().filter(|e| !e.token).count();
        let mut took_from_tokenless = false;
        if !token && (tokenless >= limits::TOKENLESS_VIEWERS || entries.len() >= limits::VIEWERS) {
            return Err(Refusal::TokenlessFull);
        }
        if token && entries.len() >= limits::VIEWERS {
            let Some(last) = entries.iter().rposition(|e| !e.token) else { return Err(Refusal::Full) };
            let evicted = entries.remove(last);
            if let Some(evict) = evicted.evict {
                let _ = evict.send(());
            }
            took_from_tokenless = true;
        }
        let (evict, evicted) = oneshot::channel();
        *next_key += 1;
        let key = *next_key;
        entries.push(Entry { key, token, evict: Some(evict) });
        Ok(Seat { viewers: self.clone(), key, evicted, took_from_tokenless })
    }

    /// Viewers seated now: (with the token, without).
    pub fn count(&self) -> (usize, usize) {
        let guard = self.entries.lock().unwrap_or_else(|e| e.into_inner());
        let token = guard.1.iter().filter(|e| e.token).count();
        (token, guard.1.len() - token)
    }

    /// Every viewer seated now.
    pub fn total(&self) -> usize {
        let (token, tokenless) = self.count();
        token + tokenless
    }
}

impl Seat {
    /// What resolves when the seat is taken away for a token holder (once; later calls get a
    /// receiver that never resolves).
    pub fn eviction(&mut self) -> oneshot::Receiver<()> {
        std::mem::replace(&mut self.evicted, oneshot::channel().1)
    }
}

impl Drop for Seat {
    fn drop(&mut self) {
        let mut guard = self.viewers.entries.lock().unwrap_or_else(|e| e.into_inner());
        guard.1.retain(|e| e.key != self.key);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Tokenless viewers fill their share only; token holders fill the rest, then take the seats
    /// of the last tokenless viewers, which are told; with every seat a token holder's, refused.
    #[test]
    fn token_holders_always_find_a_seat() {
        let viewers = Arc::new(Viewers::default());
        let mut tokenless: Vec<Seat> = (0..limits::TOKENLESS_VIEWERS).map(|_| viewers.take(false).unwrap()).collect();
        assert_eq!(viewers.take(false).err(), Some(Refusal::TokenlessFull));
        let mut holders: Vec<Seat> =
            (limits::TOKENLESS_VIEWERS..limits::VIEWERS).map(|_| viewers.take(true).unwrap()).collect();
        assert_eq!(viewers.count(), (limits::VIEWERS - limits::TOKENLESS_VIEWERS, limits::TOKENLESS_VIEWERS));
        let extra = viewers.take(true).unwrap();
        assert!(extra.took_from_tokenless);
        let mut last = tokenless.pop().unwrap();
        assert_eq!(last.eviction().try_recv(), Ok(()), "the last tokenless viewer is told");
        assert!(tokenless[0].eviction().try_recv().is_err(), "the others keep their seats");
        assert_eq!(viewers.total(), limits::VIEWERS);
        drop(last);
        assert_eq!(viewers.total(), limits::VIEWERS, "an evicted seat is not counted twice");
        holders.push(extra);
        while let Some(seat) = tokenless.pop() {
            drop(seat);
            holders.push(viewers.take(true).unwrap());
        }
        assert_eq!(viewers.take(true).err(), Some(Refusal::Full));
        drop(holders.pop());
        assert!(viewers.take(false).is_ok(), "a freed seat is free for anyone");
    }
}
