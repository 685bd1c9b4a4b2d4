//! pdo (in progress)
