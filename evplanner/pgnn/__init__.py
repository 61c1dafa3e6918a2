"""The physics-guided flight-time network (PgNN): energy sweep, polynomial fits, training, serving."""
