"""zentrack's services, and under ``core`` the pure maths they are loops around."""
