//! Enums with one name per variant: the CLI's flag values, the reports' strings.
//!
//! `named_enum!` writes, from one list of `Variant = "name"` pairs, the
//! enum, `name()`, an `ALL` list and a `FromStr` that accepts each name (ASCII
//! case-insensitively) and otherwise says `unknown <what> '<input>' (<name>, <name>, …)`.

/// Define an enum whose variants carry their CLI / report names; see the module docs.
macro_rules! named_enum {
    (
        $(#[$meta:meta])*
        $vis:vis enum $name:ident ($what:literal) {
            $( $(#[$vmeta:meta])* $variant:ident = $text:literal ),+ $(,)?
        }
    ) => {
        $(#[$meta])*
        $vis enum $name {
            $( $(#[$vmeta])* $variant ),+
        }

        impl $name {
            /// Every variant, in declaration order.
            pub const ALL: &'static [$name] = &[$($name::$variant),+];

            /// The name used on the CLI and in reports.
            pub fn name(self) -> &'static str {
                match self {
                    $($name::$variant => $text),+
                }
            }
        }

        impl std::str::FromStr for $name {
            type Err = String;
            fn from_str(s: &str) -> Result<Self, String> {
                $name::ALL
                    .iter()
                    .copied()
                    .find(|v| v.name().eq_ignore_ascii_case(s))
                    .ok_or_else(|| {
                        let names: Vec<&str> = $name::ALL.iter().map(|v| v.name()).collect();
                        format!("unknown {} '{s}' ({})", $what, names.join(", "))
                    })
            }
        }
    };
}

pub(crate) use named_enum;
