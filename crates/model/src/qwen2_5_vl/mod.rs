//! Qwen2.5-VL in candle: configuration, image processor, vision tower, M-RoPE LLM, loading of
//! Hugging Face folders, tokenizer and chat template, greedy generation and benchmarks.
//!
//! Brief overview: [`loader::load_folder`] reads a model folder into a [`model::Qwen25Vl`] plus its
//! [`processor::ImageProcessor`] and [`chat::ChatTokenizer`]; [`generate::generate`] is the
//! `bridgevla vlm generate` entry point.

pub mod bench;
pub mod chat;
pub mod config;
pub mod generate;
pub mod loader;
pub mod model;
pub mod mrope;
pub mod processor;
pub mod resize;
pub mod text;
pub mod vision;

pub use config::Qwen25VlConfig;
pub use model::{NameLayout, Prefix, Qwen25Vl};
