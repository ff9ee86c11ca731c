"""Pictures for the lessons (model, discretisation, uncertainty, constraints, obstacles)."""

__all__: list[str] = []
