"""The offline instruction parser: sentence -> skill, target objects, obstacles.

Pipeline, one pass each, all bounded by the token limit of :mod:`._text`:

1. clean and tokenise the text; tag closed-class words from :mod:`._lexicon`
   (obstacle cues, relations, determiners, colours, side and order words);
2. chunk noun phrases and name each head by meaning: its embedding against the scene's
   categories (name plus a gloss), with thresholds so a weak match is reported and a noun
   that fits nothing is an error, not a guess;
3. give each phrase a role: target, obstacle (inside an obstacle cue's clause, or marked
   "in the way"), landmark (after a relation: "the cube next to the bowl"), or excluded;
4. choose the skill by meaning: the target clause, with heads replaced by their
   categories, against each skill's description and phrasings, plus a bonus for skills
   whose target categories the sentence names;
5. pick objects: colour, side (left/right/front/back, combined), nearest/farthest, middle,
   ordinals (counted from the left), relations and plurals ("the bottles" = all of them);
6. :func:`finish_plan` checks names, fits targets to the skill, fills an implicit target.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np

from studio.language import _lexicon as lex
from studio.language._embed import Embedder, default_embedder
from studio.language._plan import ParseError, Plan, Scene, SceneObject, as_scene, finish_plan, resolve_skills
from studio.language._text import clean, singular, tokenize
from studio.skills import Skill

# Similarity thresholds (cosine, all-MiniLM-L6-v2), set on the regression set.
SURE_MATCH: float = 0.75   # a head this close to a category is taken without comment
WEAK_MATCH: float = 0.50   # from here to SURE_MATCH a match is taken with a warning
BARE_MATCH: float = 0.80   # a head without determiner or preposition must be this close
SKILL_MATCH: float = 0.45  # the best skill must be at least this close to the sentence
SKILL_MATCH_NAMED: float = 0.35  # ... or this close when the sentence names its targets
CATEGORY_BONUS: float = 0.15
ANTI_MARGIN: float = 0.06  # a skill is ruled out when an antonym phrase is this much closer  # skill score bonus when its targets cover the named categories

_MODIFIER_KINDS = frozenset({"det", "quant", "color", "shade", "dir", "nearest", "farthest", "middle", "ord"})


@dataclass
class Token:
    """A word (or a multi-word cue) with its grammatical kind."""

    text: str
    kind: str  # word, det, quant, color, shade, dir, nearest, farthest, middle, ord, prep,
    # break, punct, pron, generic, name, num, cue, cue_after, rel, not
    value: object = None


@dataclass
class Mention:
    """A noun phrase that may name objects of the scene."""

    text: str                     # the head as written ("teapot")
    category: str | None = None   # best scene category; None for "the red one"
    similarity: float = 1.0
    name: str | None = None       # a scene name given outright ("bottle_2")
    colors: list[str] = field(default_factory=list)
    not_colors: list[str] = field(default_factory=list)
    direction: tuple[float, float] = (0.0, 0.0)
    nearest: bool = False
    farthest: bool = False
    middle: bool = False
    ordinal: int | None = None
    ordinal_from_right: bool = False
    plural: bool = False
    indefinite: bool = False      # "a cube": any one will do
    unknown: bool = False         # in a noun slot but matches no object
    role: str = "target"          # target, obstacle, landmark, exclude
    relation: tuple[str, "Mention"] | None = None
    modifier_only: bool = False   # "on the left": modifiers for the previous phrase
    before: list[str] = field(default_factory=list)  # words of the phrase before the head
    after: list[str] = field(default_factory=list)   # and after it ("upright")

    @property
    def label(self) -> str:
        parts = [*self.colors, self.text]
        return " ".join(p for p in parts if p)


# 1. Tagging -------------------------------------------------------------------------------

def _match_phrase(words: Sequence[str], i: int, phrases: Iterable[tuple[str, ...]]) -> int:
    """Length of the longest phrase starting at ``words[i]`` (0 when none)."""
    best = 0
    for phrase in phrases:
        n = len(phrase)
        if n > best and tuple(words[i:i + n]) == phrase:
            best = n
    return best


_DEMONSTRATIVES = frozenset({"this", "that", "these", "those"})
_ENDS_PHRASE = lex.CLAUSE_BREAKS | lex.PREPOSITIONS | lex.COPULAS | frozenset(",;.!?:")
_NEGATIONS = {("don't",), ("dont",), ("do", "not"), ("never",), ("without",), ("not",)}


def _tag(words: list[str], scene: Scene) -> list[Token]:
    # Names said outright ("bottle_2"); a name that is also a category word ("bottle")
    # is read as the category, so that "the red bottle" still means any red bottle.
    names = {o.name: o for o in scene.objects if o.name not in scene.categories}
    tokens: list[Token] = []
    i = 0
    while i < len(words):
        w = words[i]
        nxt = words[i + 1] if i + 1 < len(words) else ""
        n = _match_phrase(words, i, lex.OBSTACLE_CUES)
        if n == 1 and w in ("obstacle", "obstacles") and i and (words[i - 1] in lex.DETERMINERS
                                                               or words[i - 1] in lex.PLURAL_QUANTIFIERS
                                                               or words[i - 1] == "other"):
            n = 0  # "avoid all obstacles": a phrase, not a cue
        if n:
            tokens.append(Token(" ".join(words[i:i + n]), "cue"))
            i += n
            continue
        n = _match_phrase(words, i, lex.OBSTACLE_CUES_AFTER)
        if n:
            tokens.append(Token(" ".join(words[i:i + n]), "cue_after"))
            i += n
            continue
        n = _match_phrase(words, i, lex.RELATIONS)
        follow = words[i + n] if n and i + n < len(words) else ""
        if follow and (follow in lex.DETERMINERS or follow in names or follow in lex.COLOR_ALIASES
                       or n > 1 and follow not in ",;.!?:"):
            tokens.append(Token(" ".join(words[i:i + n]), "rel", lex.RELATIONS[tuple(words[i:i + n])]))
            i += n
            continue
        n = _match_phrase(words, i, _NEGATIONS)
        if n:
            after = words[i + n] if i + n < len(words) else ""
            if after in lex.DETERMINERS or after in lex.COLOR_ALIASES:
                tokens.append(Token(" ".join(words[i:i + n]), "not"))
            else:  # "don't spill", "without moving": the verb's objects are obstacles
                tokens.append(Token(" ".join(words[i:i + n + 1]), "cue"))
                n += 1 if after and after not in ",;.!?:" else 0
            i += n
            continue
        tokens.append(_tag_word(w, nxt, names))
        i += 1
    return tokens


def _tag_word(w: str, nxt: str, names: dict[str, SceneObject]) -> Token:
    if w in ",;.!?:":
        return Token(w, "punct")
    if w in names:
        return Token(w, "name", names[w])
    if w.isdigit():
        return Token(w, "num", int(w))
    if w in lex.MODALS and nxt in lex.PRONOUNS:
        return Token(w, "break")
    if w in lex.COPULAS:
        return Token(w, "cop")
    if w in ("that", "which", "who") and nxt in lex.COPULAS:
        return Token(w, "pron")
    if w in lex.COLOR_ALIASES:
        return Token(w, "color", lex.COLOR_ALIASES[w])
    if w in lex.COLOR_SHADES:
        return Token(w, "shade")
    if w in lex.ORDINALS:
        return Token(w, "ord", lex.ORDINALS[w])
    if w in lex.NEAREST_WORDS:
        return Token(w, "nearest")
    if w in lex.FARTHEST_WORDS:
        return Token(w, "farthest")
    if w in lex.MIDDLE_WORDS:
        return Token(w, "middle")
    if w in lex.DIRECTIONS:
        return Token(w, "dir", lex.DIRECTIONS[w])
    if w in lex.DETERMINERS and (w not in _DEMONSTRATIVES or nxt and nxt not in _ENDS_PHRASE):
        return Token(w, "det")
    if w in lex.PLURAL_QUANTIFIERS:
        return Token(w, "quant")
    if w in lex.GENERIC_HEADS:
        return Token(w, "generic")
    if w in lex.PRONOUNS:
        return Token(w, "pron")
    if w in lex.CLAUSE_BREAKS:
        return Token(w, "break")
    if w in lex.PREPOSITIONS:
        return Token(w, "prep")
    return Token(w, "word")


# 2. Chunking and naming by meaning --------------------------------------------------------

@dataclass
class _Chunk:
    tokens: list[Token]
    slot: bool  # after a determiner, modifier, preposition, relation or cue

    @property
    def words(self) -> list[str]:
        return [t.text for t in self.tokens if t.kind == "word"]


def _chunks(tokens: list[Token]) -> list[Token | _Chunk]:
    """Group modifier/word runs into chunks; other tokens stay as they are."""
    items: list[Token | _Chunk] = []
    current: list[Token] = []

    def close() -> None:
        if current:
            prev = items[-1] if items else None
            after_slot = isinstance(prev, Token) and prev.kind in ("prep", "rel", "cue", "not")
            has_mod = any(t.kind in _MODIFIER_KINDS for t in current)
            items.append(_Chunk(list(current), after_slot or has_mod))
            current.clear()

    for tok in tokens:
        if tok.kind in _MODIFIER_KINDS or tok.kind in ("word", "generic", "name", "num"):
            if (tok.kind in _MODIFIER_KINDS and current and current[-1].kind in ("word", "generic", "name", "num")
                    and not (current[0].kind in ("det", "quant") and current[-1].kind == "word"
                             and tok.kind in ("color", "shade"))):
                close()  # "grab red cube"; but "the big red button" stays one phrase
            current.append(tok)
        else:
            close()
            items.append(tok)
    close()
    return items


class _CategoryIndex:
    """Embeddings of the scene's categories (the name, 'a NAME', and a gloss)."""

    def __init__(self, embedder: Embedder, categories: Sequence[str]) -> None:
        self.categories = list(categories)
        texts, owners = [], []
        for c in self.categories:
            for t in dict.fromkeys((c, f"a {c}", lex.CATEGORY_GLOSSES.get(c, f"a {c}"))):
                texts.append(t)
                owners.append(c)
        self._owners = np.array(owners)
        self._vectors = embedder.encode(texts, pin=True) if texts else np.zeros((0, 384), np.float32)
        self._embedder = embedder

    def score(self, phrases: Sequence[str]) -> np.ndarray:
        """Similarity of each phrase to each category, shape (len(phrases), len(categories))."""
        if not self.categories or not phrases:
            return np.zeros((len(phrases), len(self.categories)), np.float32)
        sims = self._embedder.encode(list(phrases)) @ self._vectors.T  # (P, texts)
        return np.stack([sims[:, self._owners == c].max(axis=1) for c in self.categories], axis=1)


def _head_spans(words: list[str]) -> tuple[list[tuple[int, int]], list[str]]:
    """Candidate heads of a phrase: spans of one to three words, the last one singular."""
    spans = [(a, b) for a in range(len(words)) for b in range(a + 1, min(a + 3, len(words)) + 1)]
    return spans, [" ".join(words[a:b - 1] + [singular(words[b - 1])]) for a, b in spans]


def _name_head(chunk: _Chunk, index: _CategoryIndex, scene: Scene) -> Mention | None:
    """The mention a chunk makes, or None when it names nothing (a verb, an adverb)."""
    mods = [t for t in chunk.tokens if t.kind in _MODIFIER_KINDS]
    m = Mention(text="")
    for t in mods:
        if t.kind == "color":
            m.colors.append(str(t.value))
        elif t.kind == "dir":
            dx, dy = t.value  # type: ignore[misc]
            m.direction = (m.direction[0] + dx, m.direction[1] + dy)
        elif t.kind == "nearest":
            m.nearest = True
        elif t.kind == "farthest":
            m.farthest = True
        elif t.kind == "middle":
            m.middle = True
        elif t.kind == "ord":
            m.ordinal = int(t.value)  # type: ignore[arg-type]
        elif t.kind == "quant":
            m.plural = True
    m.indefinite = any(t.kind == "det" and t.text in ("a", "an", "any") for t in chunk.tokens)
    named = [t for t in chunk.tokens if t.kind == "name"]
    if named:
        obj: SceneObject = named[-1].value  # type: ignore[assignment]
        m.text, m.name, m.category = obj.name, obj.name, obj.category
        return m
    words = chunk.words
    generic = [t for t in chunk.tokens if t.kind == "generic"]
    if not words:
        if generic:
            m.text, m.category = generic[-1].text, None
            m.plural = m.plural or generic[-1].text.endswith("s") or generic[-1].text == "rest"
            return m
        m.modifier_only = True
        return m if mods else None
    # The head is a span of one to three words ("notebook computer", "bottle" in "bottle
    # upright"), with its last word in the singular; the best match wins, a longer span on
    # a near tie. Words outside the span are verbs or particles and go to skill matching.
    spans, phrases = _head_spans(words)
    scores = index.score(phrases)  # (S, C)
    if scores.size == 0:
        best_s, best_c, sim = len(spans) - 1, -1, 0.0
    else:
        flat = scores.max(axis=1)
        top = float(flat.max())
        near = [k for k in range(len(spans)) if flat[k] >= top - 0.02]
        best_s = max(near, key=lambda k: (spans[k][1] - spans[k][0], spans[k][1]))
        best_c, sim = int(np.argmax(scores[best_s])), float(flat[best_s])
    a, b = spans[best_s]
    head = phrases[best_s]
    last = words[b - 1]
    m.before, m.after = words[:a], words[b:]
    m.plural = m.plural or singular(last) != last
    exact = best_c >= 0 and head == index.categories[best_c]
    if exact or (chunk.slot and sim >= WEAK_MATCH) or sim >= BARE_MATCH:
        m.text, m.category, m.similarity = head, index.categories[best_c], 1.0 if exact else sim
        return m
    positional = any(t.kind in ("dir", "middle", "nearest", "farthest") for t in mods)
    if positional and not generic:
        m.modifier_only, m.before, m.after = True, [], list(words)  # "on the far right upright"
        return m
    if chunk.slot and not generic:
        last = words[-1]
        if last in lex.NON_OBJECT_NOUNS or singular(last) in lex.NON_OBJECT_NOUNS or last in lex.PRONOUNS:
            return None
        m.text, m.unknown = " ".join(words[-2:]) if len(words) > 1 else last, True
        m.before, m.after = [], []
        return m
    if generic:
        m.text, m.category, m.before, m.after = generic[-1].text, None, list(words), []
        m.plural = m.plural or generic[-1].text.endswith("s")
        return m
    return None


# 3. Roles ---------------------------------------------------------------------------------

@dataclass
class _Analysis:
    mentions: list[Mention]
    skill_words: list[str]       # the target clause, heads replaced by their categories
    skill_named: str | None      # a skill named outright ("run pour")


def _is_verb_like(items: list, pos: int) -> bool:
    """A bare one-word chunk right before a determiner is a verb ("brush the pan")."""
    item, nxt = items[pos], items[pos + 1] if pos + 1 < len(items) else None
    if len(item.tokens) != 1 or item.tokens[0].kind != "word":
        return False
    return isinstance(nxt, _Chunk) and nxt.tokens[0].kind in ("det", "quant", "color", "name")


def _roles(items: list, found: dict[int, Mention]) -> list[str]:
    """The role of each item: target, obstacle, landmark or exclude (mentions), else the scope."""
    roles = ["target"] * len(items)
    scope, pending_break, pending_rel, pending_not = "target", False, False, False
    for pos, item in enumerate(items):
        kind = item.kind if isinstance(item, Token) else "chunk"
        if kind == "chunk" and pos in found:
            if found[pos].modifier_only:
                roles[pos] = scope
                continue
            pending_break = False
            roles[pos] = "landmark" if pending_rel else "exclude" if pending_not else scope
            pending_rel = pending_not = False
            continue
        if kind in ("chunk", "pron") or kind == "prep" and pending_break:
            pending_rel = False
            if pending_break:
                scope, pending_break = "target", False
        elif kind == "cue":
            scope, pending_break = "obstacle", False
            nxt = items[pos + 1] if pos + 1 < len(items) else None
            if isinstance(nxt, Token) and nxt.text in ("them", "it", "those", "these", "both"):
                _mark_antecedents(items, found, roles, pos, nxt.text == "it")
        elif kind == "cue_after":
            _mark_before(items, found, roles, pos)
        elif kind in ("punct", "break"):
            pending_break = True
        elif kind == "rel":
            pending_rel = True
        elif kind == "not":
            pending_not = True
        roles[pos] = scope
    return roles


def _mark_antecedents(items: list, found: dict[int, Mention], roles: list[str], pos: int, one: bool) -> None:
    """'There is a box and a kettle nearby, avoid them': the phrases of the sentence before."""
    for back in range(pos - 1, -1, -1):
        item = items[back]
        if isinstance(item, Token) and item.text in ".;!?":
            break
        if back in found and not found[back].modifier_only and roles[back] == "target":
            roles[back] = "obstacle"
            if one:
                break


def _mark_before(items: list, found: dict[int, Mention], roles: list[str], pos: int) -> None:
    """'the kettle and the box are in the way': mark the phrases just before the cue.

    A singular cue ("is in the way") marks one phrase; a list runs over "and", "or" and
    commas, and stops at a phrase that belongs to a preposition of the main clause
    ("into the pan, the kettle is in the way"), unless it is the first ("with the kettle
    in the way").
    """
    singular_cue = items[pos].text.split()[0] in ("is", "as") and "obstacles" not in items[pos].text
    marked = 0
    for back in range(pos - 1, -1, -1):
        item = items[back]
        if back in found and not found[back].modifier_only:
            if roles[back] == "landmark":
                continue
            before = items[back - 1] if back > 0 else None
            after_prep = isinstance(before, Token) and before.kind == "prep"
            if after_prep and marked:
                break
            if roles[back] == "target":
                roles[back] = "obstacle"
            marked += 1
            if singular_cue or after_prep:
                break
        elif isinstance(item, Token) and (item.text in (",", "and", "or") or item.kind == "rel"):
            continue
        elif back in found or isinstance(item, Token) and item.kind == "cop":
            continue
        elif (isinstance(item, Token) and item.kind == "prep" and back + 1 in found
              and found[back + 1].modifier_only):
            continue  # "the kettle on the left is in the way"
        else:
            break


_ROBOT_WORDS = frozenset({"robot", "you", "me", "us", "base", "gripper", "arm", "hand", "camera"})


def _names_robot(items: list, pos: int) -> bool:
    """Whether the item at ``pos`` is the robot itself ("nearest to the robot", "closest to you")."""
    if pos >= len(items):
        return False
    item = items[pos]
    words = item.words if isinstance(item, _Chunk) else [item.text]
    return bool(_ROBOT_WORDS & set(words))


def _analyse(words: list[str], scene: Scene, index: _CategoryIndex, skills: Sequence[Skill]) -> _Analysis:
    items = _chunks(_tag(words, scene))
    found: dict[int, Mention] = {}
    chunks = [pos for pos, item in enumerate(items) if isinstance(item, _Chunk) and not _is_verb_like(items, pos)]
    index.score([p for pos in chunks for p in _head_spans(items[pos].words)[1]])  # one batch for all heads
    for pos, item in enumerate(items):
        if isinstance(item, _Chunk) and not _is_verb_like(items, pos):
            m = _name_head(item, index, scene)
            if m is not None:
                _attach_number(item, m, scene)
                found[pos] = m
    roles = _roles(items, found)
    mentions: list[Mention] = []
    skill_words: list[str] = []
    for pos, item in enumerate(items):
        m = found.get(pos)
        if m is not None and m.modifier_only and _coordinated(items, found, pos):
            ahead = found[pos + 2]  # "the red and green cubes": red belongs to the cubes
            ahead.colors.extend(m.colors)
        elif m is not None and m.modifier_only and pos and isinstance(items[pos - 1], Token) \
                and items[pos - 1].kind == "not" and mentions:
            mentions[-1].not_colors.extend(m.colors)  # "the cube that is not red"
        elif m is not None and m.modifier_only:
            _attach_modifiers(m, mentions, items, pos)
            if roles[pos] == "target":
                skill_words.extend(m.after)
        elif m is not None:
            m.role = roles[pos]
            if m.role == "landmark" and mentions:
                owner = next((x for x in reversed(mentions) if x.role != "landmark"), mentions[-1])
                kind = next(str(t.value) for t in reversed(items[:pos]) if isinstance(t, Token) and t.kind == "rel")
                owner.relation = (kind, m)
            elif m.role == "landmark":
                m.role = "target"
            mentions.append(m)
            if m.role == "target":
                skill_words.extend([*m.before, m.category or m.text, *m.after])
        elif isinstance(item, Token) and item.kind == "rel" and mentions and _names_robot(items, pos + 1):
            owner = mentions[-1]  # "the sphere nearest to the robot"
            owner.farthest, owner.nearest = item.value == "far", item.value != "far"
        elif roles[pos] == "target":
            if isinstance(item, _Chunk):
                skill_words.extend(item.words)
            elif item.kind in ("prep", "word"):
                skill_words.append(item.text)
    skill_named = next((s.name for s in skills if s.name in words and "_" in s.name), None)
    return _Analysis(mentions, skill_words, skill_named)


def _coordinated(items: list, found: dict[int, Mention], pos: int) -> bool:
    """Modifiers joined by 'and'/'or' to the next phrase, not after a preposition."""
    prev = items[pos - 1] if pos > 0 else None
    conj = items[pos + 1] if pos + 1 < len(items) else None
    return (not (isinstance(prev, Token) and prev.kind == "prep") and isinstance(conj, Token)
            and conj.text in ("and", "or") and pos + 2 in found and not found[pos + 2].modifier_only
            and bool(found[pos].colors))


def _attach_modifiers(mods: Mention, mentions: list[Mention], items: list, pos: int) -> None:
    """'the bottle on the left', 'the second bottle from the right'."""
    if not mentions:
        return
    target = mentions[-1]
    prev = items[pos - 1] if pos > 0 else None
    if isinstance(prev, Token) and prev.text == "from" and target.ordinal is not None:
        target.ordinal_from_right = mods.direction[1] < 0
        return
    dx, dy = target.direction
    target.direction = (dx + mods.direction[0], dy + mods.direction[1])
    target.nearest |= mods.nearest
    target.farthest |= mods.farthest
    target.middle |= mods.middle
    target.colors.extend(mods.colors)


def _attach_number(chunk: _Chunk, m: Mention, scene: Scene) -> None:
    """'bottle 2' names bottle_2 (and 'bottle 1' the plain bottle) when the scene has it."""
    nums = [t for t in chunk.tokens if t.kind == "num"]
    if nums and m.category and m.name is None:
        n = int(nums[-1].value)  # type: ignore[arg-type]
        name = m.category if n == 1 else f"{m.category}_{n}"
        if scene.get(name) is not None:
            m.name = name


# 4. Skill by meaning ----------------------------------------------------------------------

class _SkillIndex:
    def __init__(self, embedder: Embedder, skills: Sequence[Skill]) -> None:
        self.skills = list(skills)
        texts, owners = [], []
        for i, s in enumerate(self.skills):
            phrases = (s.description, s.name.replace("_", " "), *lex.SKILL_PHRASES.get(s.name, ()))
            for p in dict.fromkeys(phrases):
                texts.append(p)
                owners.append(i)
        anti, anti_owners = [], []
        for i, s in enumerate(self.skills):
            for p in lex.SKILL_ANTI_PHRASES.get(s.name, ()):
                anti.append(p)
                anti_owners.append(i)
        self._owners, self._anti_owners = np.array(owners), np.array(anti_owners, dtype=int)
        self._vectors = embedder.encode(texts + anti, pin=True)
        self._n = len(texts)
        self._embedder = embedder

    def similarities(self, sentence: str) -> np.ndarray:
        """Closeness to each skill; -1 where the sentence is closer to what the skill is not."""
        sims = self._embedder.encode([sentence])[0] @ self._vectors.T
        pro, anti = sims[:self._n], sims[self._n:]
        out = np.array([pro[self._owners == i].max() for i in range(len(self.skills))])
        for i in range(len(self.skills)):
            mine = anti[self._anti_owners == i]
            if mine.size and mine.max() > out[i] + ANTI_MARGIN:
                out[i] = -1.0
        return out


def _choose_skill(analysis: _Analysis, text: str, skill_index: _SkillIndex, scene: Scene) -> Skill:
    skills = skill_index.skills
    if analysis.skill_named:
        return next(s for s in skills if s.name == analysis.skill_named)
    sentence = " ".join(analysis.skill_words) or text
    sims = skill_index.similarities(sentence)
    named = {m.category for m in analysis.mentions if m.role == "target" and m.category}
    present = set(scene.categories)
    scores = []
    for s, sim in zip(skills, sims):
        cover = len(named & set(s.targets)) / len(named) if named else 0.0
        feasible = sum(c in present for c in s.targets) / len(s.targets)
        scores.append(sim + CATEGORY_BONUS * cover + 0.05 * feasible)
    best = int(np.argmax(scores))
    covered = bool(named) and named <= set(skills[best].targets)
    if sims[best] < SKILL_MATCH and not (covered and sims[best] >= SKILL_MATCH_NAMED):
        shown = text if len(text) <= 60 else text[:57] + "..."
        raise ParseError(f"no skill matches {shown!r}; skills: {', '.join(s.name for s in skills)}")
    return skills[best]


# 5. Picking objects -----------------------------------------------------------------------

def _xy(o: SceneObject) -> np.ndarray:
    return np.array(o.position[:2])


def _options(objects: Sequence[SceneObject]) -> str:
    return "; ".join(o.describe() for o in objects)


def _select(m: Mention, candidates: list[SceneObject], scene: Scene, exclude: set[str]) -> list[SceneObject]:
    """Narrow ``candidates`` by the mention's relation, side, order and distance words."""
    if m.relation is not None:
        kind, landmark = m.relation
        anchors = _ground(landmark, scene, None, set())
        if len(anchors) != 1:
            raise ParseError(f"'{landmark.label}' matches {len(anchors)} objects ({_options(anchors)}); "
                             "say which one you mean")
        a = _xy(anchors[0])
        candidates = [c for c in candidates if c.name != anchors[0].name]
        side = {"left": (1, 1), "right": (1, -1), "front": (0, 1), "behind": (0, -1)}.get(kind)
        if side is not None:
            axis, sign = side
            candidates = [c for c in candidates if sign * (_xy(c)[axis] - a[axis]) > 0]
        if candidates:
            d = [float(np.linalg.norm(_xy(c) - a)) for c in candidates]
            pick = int(np.argmax(d)) if kind == "far" else int(np.argmin(d))
            candidates = [candidates[pick]]
        else:
            raise ParseError(f"no {m.label} is {kind} of {anchors[0].name}")
    if m.plural or len(candidates) <= 1:
        return candidates
    if m.ordinal is not None:
        order = sorted(candidates, key=lambda c: c.position[1], reverse=not m.ordinal_from_right)
        k = m.ordinal - 1 if m.ordinal > 0 else len(order) + m.ordinal
        if not 0 <= k < len(order):
            raise ParseError(f"there are only {len(order)} {m.category or 'object'}s; "
                             f"'{m.ordinal}' is out of range")
        return [order[k]]
    if m.middle and len(candidates) % 2 == 1:
        return [sorted(candidates, key=lambda c: c.position[1])[len(candidates) // 2]]
    if (m.nearest or m.farthest) and m.direction == (0.0, 0.0):  # "furthest left" is a side
        d = [float(np.linalg.norm(_xy(c))) for c in candidates]
        return [candidates[int(np.argmax(d) if m.farthest else np.argmin(d))]]
    if m.direction != (0.0, 0.0):
        v = np.array(m.direction)
        proj = [float(_xy(c) @ v) for c in candidates]
        best = max(proj)
        top = [c for c, p in zip(candidates, proj) if p >= best - 0.01]
        return top
    return candidates


def _ground(m: Mention, scene: Scene, categories: Sequence[str] | None, exclude: set[str]) -> list[SceneObject]:
    """Objects of the scene that ``m`` may mean (several when it does not say which)."""
    if m.name is not None:
        return [o for o in scene.objects if o.name == m.name]
    if m.category is not None:
        candidates = scene.of_category(m.category)
    elif categories:
        candidates = [o for o in scene.objects if o.category in categories]
    else:
        candidates = list(scene.objects)
    candidates = [o for o in candidates if o.name not in exclude and o.color not in m.not_colors]
    if m.colors:
        coloured = [o for o in candidates if o.color in m.colors]
        if not coloured:
            kind = m.category or "object"
            have = ", ".join(sorted({o.color or "no colour" for o in candidates})) or "none"
            raise ParseError(f"no {' or '.join(m.colors)} {kind} in the scene; the {kind}s there are: {have}")
        candidates = coloured
    return _select(m, candidates, scene, exclude)


# 6. The parser ----------------------------------------------------------------------------

class OfflineParser:
    """Offline instruction parser (the embedded default backend).

    Args:
        embedder: Sentence embeddings; the process-wide all-MiniLM-L6-v2 when None.
    """

    source = "offline"

    def __init__(self, embedder: Embedder | None = None) -> None:
        self._embedder = embedder or default_embedder()
        self._category_cache: dict[tuple[str, ...], _CategoryIndex] = {}
        self._skill_cache: dict[tuple[str, ...], _SkillIndex] = {}

    @property
    def embedder(self) -> Embedder:
        return self._embedder

    def _indices(self, scene: Scene, skills: Sequence[Skill]) -> tuple[_CategoryIndex, _SkillIndex]:
        cats = tuple(sorted(scene.categories))
        if cats not in self._category_cache:
            self._category_cache[cats] = _CategoryIndex(self._embedder, cats)
        names = tuple(s.name for s in skills)
        if names not in self._skill_cache:
            self._skill_cache[names] = _SkillIndex(self._embedder, skills)
        return self._category_cache[cats], self._skill_cache[names]

    def parse(self, text: str, objects, *, skills: Iterable[str] | None = None) -> Plan:
        """Parse ``text`` against the scene ``objects`` and the allowed ``skills``.

        Args:
            text: The user's instruction.
            objects: A :class:`Scene`, SceneObjects, or OBJECTS.json dictionaries.
            skills: Names of the skills the plan may use; the whole registry when None.

        Returns:
            A :class:`Plan` naming only objects of the scene and one of the skills.

        Raises:
            ParseError: the sentence cannot be carried out; the message says why.
        """
        scene = as_scene(objects)
        allowed = resolve_skills(skills)
        cleaned = clean(text)
        if not scene.objects:
            raise ParseError("the scene has no objects; nothing to act on")
        words = tokenize(cleaned)
        category_index, skill_index = self._indices(scene, allowed)
        analysis = _analyse(words, scene, category_index, allowed)
        skill = _choose_skill(analysis, cleaned, skill_index, scene)
        return _plan_for(skill, analysis, scene, allowed)


def _plan_for(skill: Skill, analysis: _Analysis, scene: Scene, allowed: Sequence[Skill]) -> Plan:
    absent = [c for c in dict.fromkeys(skill.targets) if not scene.of_category(c)]
    if absent:
        raise ParseError(f"skill {skill.name} needs {' and '.join('a ' + c for c in absent)}, and the scene has "
                         f"none; the scene has {scene.names_text()}")
    warnings: list[str] = []
    for m in analysis.mentions:
        if not m.unknown and m.category and m.similarity < SURE_MATCH and m.name is None:
            warnings.append(f"read '{m.text}' as {m.category} (weak match, similarity {m.similarity:.2f})")
    excluded: set[str] = set()
    for m in analysis.mentions:
        if m.role == "exclude" and not m.unknown:
            excluded.update(o.name for o in _ground(m, scene, skill.targets, set()))
    targets = _pick_targets(skill, analysis, scene, excluded, warnings)
    obstacles = _pick_obstacles(analysis, scene, set(targets), warnings)
    unknown = [m for m in analysis.mentions if m.unknown and m.role in ("target", "obstacle")]
    named_slots = len({scene.get(t).category for t in targets})  # type: ignore[union-attr]
    for m in unknown:
        if m.role == "obstacle" or named_slots < len(set(skill.targets)):
            raise ParseError(f"no object matches '{m.text}'; the scene has {scene.names_text()}")
        warnings.append(f"ignored '{m.text}': no object of the scene matches it")
    return finish_plan(skill.name, targets, obstacles, scene, allowed, source="offline", warnings=warnings)


def _pick_targets(skill: Skill, analysis: _Analysis, scene: Scene, excluded: set[str],
                  warnings: list[str]) -> list[str]:
    targets: list[str] = []
    named = [m for m in analysis.mentions if m.role == "target" and not m.unknown and m.category]
    generic = [m for m in analysis.mentions if m.role == "target" and not m.unknown and not m.category]
    for m in named + generic:
        filled = {scene.get(t).category for t in targets}  # type: ignore[union-attr]
        if m.category is None and all(c in filled for c in skill.targets):
            continue  # "the object" after every target is named adds nothing
        if m.category is not None and m.category not in skill.targets:
            raise ParseError(f"skill {skill.name} expects targets {', '.join(skill.targets)}; "
                             f"'{m.label}' is a {m.category}")
        open_cats = [c for c in skill.targets if c not in filled]
        found = _ground(m, scene, open_cats or skill.targets, excluded)
        if not found:
            raise ParseError(f"nothing in the scene fits '{m.label}' for skill {skill.name}; "
                             f"the scene has {scene.names_text()}")
        if len(found) > 1 and m.indefinite and not m.plural:
            found = [min(found, key=lambda o: float(np.linalg.norm(_xy(o))))]
            warnings.append(f"'{m.label}' could be any of several; took {found[0].name}, the nearest to the robot")
        if len(found) > 1:
            raise ParseError(f"'{m.label}' could be any of {len(found)} objects: {_options(found)}; "
                             "say which (by colour, left/right, front/back, nearest, or name)")
        if found[0].name not in targets:
            targets.append(found[0].name)
    return targets


_EVERYTHING = frozenset({"everything", "anything", "rest", "objects", "things", "items", "obstacles", "obstacle"})


def _pick_obstacles(analysis: _Analysis, scene: Scene, targets: set[str], warnings: list[str]) -> list[str]:
    obstacles: list[str] = []
    target_categories = sorted({scene.get(t).category for t in targets})  # type: ignore[union-attr]
    for m in analysis.mentions:
        if m.role != "obstacle" or m.unknown:
            continue
        # "the others", "the other ones": the other objects of the targets' categories;
        # "everything else", "all obstacles", "the other objects": every other object.
        others = m.category is None and (m.text in ("others", "ones") or m.text == "one" and "other" in m.before)
        if m.category is None and m.text in _EVERYTHING:
            m.plural = True
        found = _ground(m, scene, target_categories if others else None, targets)
        if not found:
            warnings.append(f"'{m.label}' names only a target; nothing more to avoid")
            continue
        if len(found) > 1 and not m.plural:
            warnings.append(f"'{m.label}' could be any of {', '.join(o.name for o in found)}; avoiding all of them")
        obstacles.extend(o.name for o in found if o.name not in obstacles)
    return obstacles
