//! The seeded synthetic reef dive (placeholder).
