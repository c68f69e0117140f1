"""A byte-level tokenizer for backbones built from a config (random weights).

Real checkpoints bring their own tokenizer (`AutoTokenizer.from_pretrained(local_dir)`).
Random-weight architectures have none, so this builds one with the `tokenizers` library:
256 byte tokens (ids 0-255, so any text encodes) followed by the family's special tokens.
It saves and reloads like any Hugging Face tokenizer.
"""

from __future__ import annotations

from tokenizers import Tokenizer, decoders, models, pre_tokenizers
from transformers import PreTrainedTokenizerFast

PAD_TOKEN = "<|pad|>"


def build_byte_tokenizer(special_tokens: list[str]) -> PreTrainedTokenizerFast:
    alphabet = pre_tokenizers.ByteLevel.alphabet()
    vocab = {ch: i for i, ch in enumerate(sorted(alphabet))}
    tok = Tokenizer(models.BPE(vocab=vocab, merges=[]))
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=False)
    tok.decoder = decoders.ByteLevel()
    fast = PreTrainedTokenizerFast(tokenizer_object=tok, pad_token=PAD_TOKEN)
    fast.add_special_tokens({"additional_special_tokens": [t for t in special_tokens if t != PAD_TOKEN]})
    return fast


def special_ids(tokenizer, tokens: list[str]) -> dict[str, int]:
    ids = {}
    for t in tokens:
        i = tokenizer.convert_tokens_to_ids(t)
        if i is None or i == tokenizer.unk_token_id:
            raise KeyError(t)
        ids[t] = int(i)
    return ids
