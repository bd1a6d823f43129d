"""The shipped scenario files (package data): ``duallane run NAME`` finds ``NAME.toml`` here."""
