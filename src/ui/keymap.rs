//! Keys to actions: a pure mapping from crossterm key events.
//!
//! The table [`KEYMAP`] is the single source for the on-screen help line, the
//! help overlay and the README. Entries with `" / "` in the key column pair up
//! with the same number of `" / "`-separated descriptions.
//!
//! Semantics the app implements (the UI only reports the key):
//! - **Manual sticks are held briefly.** Terminals send no key-release events,
//!   so a stick key sets its stick for a short hold time
//!   ([`SUGGESTED_STICK_HOLD_MS`]) after the last press; the terminal's key
//!   auto-repeat (reported as `Repeat` or as repeated `Press` events) keeps it
//!   held. `Space` zeroes all sticks at once.
//! - **Emergency needs two presses.** The first `!` arms, a second within about
//!   1.5 s cuts the motors; the view shows the armed state.
//! - **Quit lands first** when airborne.
//!
//! Only `Press` events map; `Release` events are ignored, and `Repeat` events
//! map only for stick keys (holding `t` or `!` must not fire twice).

use crossterm::event::{KeyCode, KeyEvent, KeyEventKind, KeyModifiers};

use crate::control::Operator;

/// How long the app should keep a manual stick deflected after the last
/// press or repeat of its key, in milliseconds. Long enough to bridge the
/// terminal's initial auto-repeat delay (typically 250..500 ms).
pub const SUGGESTED_STICK_HOLD_MS: u64 = 500;

pub use crate::control::Stick;

/// What a key asks the app to do: a request for the flight, or one the UI keeps.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum Action {
    /// A request for the flight (takeoff, land, emergency, Auto, sticks, speed, quit).
    Fly(Operator),
    /// Start or stop recording.
    ToggleRecording,
    /// Show or hide the key help.
    Help,
}

impl Action {
    /// The flight's request for this key; `None` for the keys the UI handles itself (help,
    /// recording).
    pub fn operator(self) -> Option<Operator> {
        match self {
            Action::Fly(op) => Some(op),
            Action::ToggleRecording | Action::Help => None,
        }
    }

    /// The description used in [`KEYMAP`] for this action.
    pub fn description(self) -> &'static str {
        match self {
            Action::Fly(Operator::Takeoff) => "take off",
            Action::Fly(Operator::Land) => "land",
            Action::Fly(Operator::Emergency) => "EMERGENCY (press twice)",
            Action::Fly(Operator::ToggleAuto) => "auto on/off",
            Action::Fly(Operator::Manual(Stick::Hover)) => "hover",
            Action::Fly(Operator::Manual(Stick::Forward)) => "forward",
            Action::Fly(Operator::Manual(Stick::Back)) => "back",
            Action::Fly(Operator::Manual(Stick::Left)) => "left",
            Action::Fly(Operator::Manual(Stick::Right)) => "right",
            Action::Fly(Operator::Manual(Stick::Up)) => "up",
            Action::Fly(Operator::Manual(Stick::Down)) => "down",
            Action::Fly(Operator::Manual(Stick::YawLeft)) => "yaw left",
            Action::Fly(Operator::Manual(Stick::YawRight)) => "yaw right",
            Action::Fly(Operator::SpeedUp) => "faster",
            Action::Fly(Operator::SpeedDown) => "slower",
            Action::ToggleRecording => "record",
            Action::Fly(Operator::Quit) => "quit",
            Action::Help => "help",
        }
    }
}

/// The keymap, `(keys, descriptions)`, most important first. Keys joined with
/// `" / "` pair up with descriptions joined the same way.
pub const KEYMAP: &[(&str, &str)] = &[
    ("q", "quit"),
    ("?", "help"),
    ("!", "EMERGENCY (press twice)"),
    ("t", "take off"),
    ("l", "land"),
    ("a", "auto on/off"),
    ("Space", "hover"),
    ("↑ / ↓", "forward / back"),
    ("← / →", "yaw left / yaw right"),
    ("w / s", "up / down"),
    ("z / x", "left / right"),
    ("+ / -", "faster / slower"),
    ("r", "record"),
    ("Ctrl-C", "quit"),
];

/// [`KEYMAP`] as a Markdown table, for the README.
pub fn keymap_markdown() -> String {
    let mut out = String::from("| key | action |\n| --- | --- |\n");
    for (keys, desc) in KEYMAP {
        let keys = keys
            .split(" / ")
            .map(|k| format!("`{k}`"))
            .collect::<Vec<_>>()
            .join(" / ");
        out.push_str(&format!("| {keys} | {desc} |\n"));
    }
    out
}

/// Map a key event to an action. Pure; `None` for unbound keys, releases,
/// and repeats of non-stick keys.
pub fn map_key(event: &KeyEvent) -> Option<Action> {
    let action = match event.kind {
        KeyEventKind::Release => return None,
        KeyEventKind::Press | KeyEventKind::Repeat => base_action(event.code, event.modifiers)?,
    };
    if event.kind == KeyEventKind::Repeat && !matches!(action, Action::Fly(Operator::Manual(_))) {
        return None;
    }
    Some(action)
}

fn base_action(code: KeyCode, mods: KeyModifiers) -> Option<Action> {
    let chorded =
        KeyModifiers::CONTROL | KeyModifiers::ALT | KeyModifiers::SUPER | KeyModifiers::META;
    if mods.contains(KeyModifiers::CONTROL) {
        // The only control chord: Ctrl-C quits (raw mode delivers it as a key).
        return match code {
            KeyCode::Char('c' | 'C') if !mods.intersects(chorded - KeyModifiers::CONTROL) => {
                Some(Action::Fly(Operator::Quit))
            }
            _ => None,
        };
    }
    if mods.intersects(chorded) {
        return None;
    }
    let action = match code {
        KeyCode::Up => Action::Fly(Operator::Manual(Stick::Forward)),
        KeyCode::Down => Action::Fly(Operator::Manual(Stick::Back)),
        KeyCode::Left => Action::Fly(Operator::Manual(Stick::YawLeft)),
        KeyCode::Right => Action::Fly(Operator::Manual(Stick::YawRight)),
        KeyCode::Char(c) => match c.to_ascii_lowercase() {
            'q' => Action::Fly(Operator::Quit),
            '?' => Action::Help,
            '!' => Action::Fly(Operator::Emergency),
            't' => Action::Fly(Operator::Takeoff),
            'l' => Action::Fly(Operator::Land),
            'a' => Action::Fly(Operator::ToggleAuto),
            ' ' => Action::Fly(Operator::Manual(Stick::Hover)),
            'w' => Action::Fly(Operator::Manual(Stick::Up)),
            's' => Action::Fly(Operator::Manual(Stick::Down)),
            'z' => Action::Fly(Operator::Manual(Stick::Left)),
            'x' => Action::Fly(Operator::Manual(Stick::Right)),
            '+' | '=' => Action::Fly(Operator::SpeedUp),
            '-' | '_' => Action::Fly(Operator::SpeedDown),
            'r' => Action::ToggleRecording,
            _ => return None,
        },
        _ => return None,
    };
    Some(action)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crossterm::event::KeyEventState;

    fn key_for_label(label: &str) -> KeyEvent {
        let (code, mods) = match label {
            "Space" => (KeyCode::Char(' '), KeyModifiers::NONE),
            "↑" => (KeyCode::Up, KeyModifiers::NONE),
            "↓" => (KeyCode::Down, KeyModifiers::NONE),
            "←" => (KeyCode::Left, KeyModifiers::NONE),
            "→" => (KeyCode::Right, KeyModifiers::NONE),
            "Ctrl-C" => (KeyCode::Char('c'), KeyModifiers::CONTROL),
            other => {
                let mut chars = other.chars();
                let c = chars.next().unwrap();
                assert!(chars.next().is_none(), "unknown key label {other:?}");
                let mods = if c.is_ascii_punctuation() && !matches!(c, '-') {
                    KeyModifiers::SHIFT
                } else {
                    KeyModifiers::NONE
                };
                (KeyCode::Char(c), mods)
            }
        };
        KeyEvent::new(code, mods)
    }

    fn with_kind(mut ev: KeyEvent, kind: KeyEventKind) -> KeyEvent {
        ev.kind = kind;
        ev
    }

    fn entries() -> Vec<(&'static str, &'static str)> {
        let mut out = Vec::new();
        for (keys, descs) in KEYMAP {
            let keys: Vec<&str> = keys.split(" / ").collect();
            let descs: Vec<&str> = descs.split(" / ").collect();
            assert_eq!(keys.len(), descs.len(), "{keys:?} vs {descs:?}");
            out.extend(keys.into_iter().zip(descs));
        }
        out
    }

    #[test]
    fn every_keymap_entry_maps_to_its_action() {
        for (key, desc) in entries() {
            let action = map_key(&key_for_label(key))
                .unwrap_or_else(|| panic!("{key:?} ({desc}) maps to nothing"));
            assert_eq!(action.description(), desc, "key {key:?} -> {action:?}");
        }
    }

    #[test]
    fn every_action_is_documented() {
        let documented: Vec<Action> = entries()
            .into_iter()
            .filter_map(|(k, _)| map_key(&key_for_label(k)))
            .collect();
        let all = [
            Action::Fly(Operator::Takeoff),
            Action::Fly(Operator::Land),
            Action::Fly(Operator::Emergency),
            Action::Fly(Operator::ToggleAuto),
            Action::Fly(Operator::SpeedUp),
            Action::Fly(Operator::SpeedDown),
            Action::ToggleRecording,
            Action::Fly(Operator::Quit),
            Action::Help,
            Action::Fly(Operator::Manual(Stick::Hover)),
            Action::Fly(Operator::Manual(Stick::Forward)),
            Action::Fly(Operator::Manual(Stick::Back)),
            Action::Fly(Operator::Manual(Stick::Left)),
            Action::Fly(Operator::Manual(Stick::Right)),
            Action::Fly(Operator::Manual(Stick::Up)),
            Action::Fly(Operator::Manual(Stick::Down)),
            Action::Fly(Operator::Manual(Stick::YawLeft)),
            Action::Fly(Operator::Manual(Stick::YawRight)),
        ];
        for a in all {
            assert!(documented.contains(&a), "{a:?} has no key in KEYMAP");
        }
    }

    #[test]
    fn keys_are_not_bound_twice() {
        let e = entries();
        for (i, (k, _)) in e.iter().enumerate() {
            assert!(!e[..i].iter().any(|(k2, _)| k2 == k), "{k:?} listed twice");
        }
    }

    #[test]
    fn release_events_are_ignored() {
        for (key, _) in entries() {
            let ev = with_kind(key_for_label(key), KeyEventKind::Release);
            assert_eq!(map_key(&ev), None, "release of {key:?}");
        }
    }

    #[test]
    fn repeats_only_for_sticks() {
        for (key, _) in entries() {
            let press = map_key(&key_for_label(key));
            let repeat = map_key(&with_kind(key_for_label(key), KeyEventKind::Repeat));
            match press {
                Some(Action::Fly(Operator::Manual(_))) => assert_eq!(repeat, press, "{key:?}"),
                _ => assert_eq!(repeat, None, "{key:?}"),
            }
        }
    }

    #[test]
    fn shift_and_caps_are_tolerated_but_chords_are_not() {
        assert_eq!(
            map_key(&KeyEvent::new(KeyCode::Char('T'), KeyModifiers::SHIFT)),
            Some(Action::Fly(Operator::Takeoff))
        );
        assert_eq!(
            map_key(&KeyEvent::new(KeyCode::Char('!'), KeyModifiers::NONE)),
            Some(Action::Fly(Operator::Emergency))
        );
        assert_eq!(
            map_key(&KeyEvent::new(KeyCode::Char('t'), KeyModifiers::ALT)),
            None
        );
        assert_eq!(
            map_key(&KeyEvent::new(KeyCode::Char('t'), KeyModifiers::CONTROL)),
            None
        );
        assert_eq!(
            map_key(&KeyEvent::new(
                KeyCode::Char('c'),
                KeyModifiers::CONTROL | KeyModifiers::ALT
            )),
            None
        );
        assert_eq!(
            map_key(&KeyEvent::new(KeyCode::Char('1'), KeyModifiers::NONE)),
            None,
            "unshifted 1 is not the emergency key"
        );
        assert_eq!(
            map_key(&KeyEvent::new(KeyCode::F(1), KeyModifiers::NONE)),
            None
        );
    }

    #[test]
    fn event_state_does_not_matter() {
        let mut ev = KeyEvent::new(KeyCode::Char('l'), KeyModifiers::NONE);
        ev.state = KeyEventState::CAPS_LOCK;
        assert_eq!(map_key(&ev), Some(Action::Fly(Operator::Land)));
    }

    #[test]
    fn markdown_table_has_every_entry() {
        let md = keymap_markdown();
        assert_eq!(md.lines().count(), KEYMAP.len() + 2);
        assert!(md.contains("| `↑` / `↓` | forward / back |"));
        assert!(md.contains("| `!` | EMERGENCY (press twice) |"));
    }

    #[test]
    fn stick_rc() {
        assert_eq!(Stick::Forward.rc(40), [0, 40, 0, 0]);
        assert_eq!(Stick::YawLeft.rc(200), [0, 0, 0, -100]);
        assert_eq!(Stick::Hover.rc(50), [0; 4]);
        for s in [
            Stick::Left,
            Stick::Right,
            Stick::Up,
            Stick::Down,
            Stick::Back,
        ] {
            let rc = s.rc(100);
            assert_eq!(rc.iter().filter(|v| **v != 0).count(), 1, "{s:?}");
        }
    }
}
