"""Pure component models: each module holds a frozen parameter dataclass, state dataclasses and pure functions."""
