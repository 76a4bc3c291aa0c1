//! Text descriptions from ground truth: what is at a pixel or dominates an image window, in
//! the phrasing of the prompts used for grounding ("a red mug", "the handle of a mug",
//! "a white object", "the table"). Used to train and evaluate encoders against the scene.

use serde::{Deserialize, Serialize};

use crate::error::SynthError;
use crate::gt::SceneGt;
use crate::io::ViewGt;

/// What a description refers to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Target {
    Background,
    Table,
    /// A whole object (or its main part).
    Object,
    /// A named part that is not the object's main part ("handle").
    Part,
}

/// A description of a pixel or window.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Description {
    /// The canonical text.
    pub text: String,
    /// Alternative phrasings, the canonical text first.
    pub phrasings: Vec<String>,
    pub target: Target,
    /// Instance id (0 nothing, 1 table, objects from 2).
    pub instance: u16,
    /// Global part id (0 nothing, 1 table top).
    pub part_id: u16,
    pub class: Option<String>,
    pub colour: Option<String>,
    pub part: Option<String>,
    /// Fraction of the window's pixels that the description covers (1 for a pixel).
    pub fraction: f32,
}

/// "a" or "an" followed by `words`.
pub fn with_article(words: &str) -> String {
    let vowel = words
        .chars()
        .next()
        .is_some_and(|c| "aeiouAEIOU".contains(c));
    format!("{} {words}", if vowel { "an" } else { "a" })
}

/// Describes the thing with instance id `instance` and global part id `part` in `scene`.
/// An object's main part (and a part id that does not belong to it) describes the object.
pub fn describe_ids(scene: &SceneGt, instance: u16, part: u16) -> Description {
    let base = |text: &str, phrasings: Vec<String>, target| Description {
        text: text.to_string(),
        phrasings,
        target,
        instance,
        part_id: part,
        class: None,
        colour: None,
        part: None,
        fraction: 1.0,
    };
    if instance == 1 {
        return base(
            "the table",
            vec![
                "the table".into(),
                "a wooden table".into(),
                "the table top".into(),
            ],
            Target::Table,
        );
    }
    let Some(obj) = scene.object(instance) else {
        return base(
            "the background",
            vec!["the background".into(), "a white background".into()],
            Target::Background,
        );
    };
    let noun = &obj.noun;
    let colour = &obj.colour;
    let the_part = obj.parts.iter().find(|p| p.id == part && !p.main);
    match the_part {
        Some(p) => {
            let text = format!("the {} of {}", p.name, with_article(noun));
            let mut phrasings = vec![
                text.clone(),
                format!("the {} of the {colour} {noun}", p.name),
                format!("the {} {}", p.colour, p.name),
                format!("{} part", with_article(&p.colour)),
            ];
            phrasings.dedup();
            Description {
                text,
                phrasings,
                target: Target::Part,
                instance,
                part_id: part,
                class: Some(obj.class.clone()),
                colour: Some(p.colour.clone()),
                part: Some(p.name.clone()),
                fraction: 1.0,
            }
        }
        None => {
            let text = with_article(&format!("{colour} {noun}"));
            Description {
                phrasings: vec![
                    text.clone(),
                    format!("the {colour} {noun}"),
                    with_article(noun),
                    with_article(&format!("{colour} object")),
                ],
                text,
                target: Target::Object,
                instance,
                part_id: part,
                class: Some(obj.class.clone()),
                colour: Some(colour.clone()),
                part: obj.parts.iter().find(|p| p.main).map(|p| p.name.clone()),
                fraction: 1.0,
            }
        }
    }
}

/// Describes what the centre ray of pixel `(u, v)` hits.
pub fn describe_pixel(
    scene: &SceneGt,
    view: &ViewGt,
    u: u32,
    v: u32,
) -> Result<Description, SynthError> {
    let (w, h) = (view.width(), view.height());
    if u >= w || v >= h {
        return Err(SynthError::OutOfImage {
            u,
            v,
            width: w,
            height: h,
        });
    }
    let k = (v * w + u) as usize;
    Ok(describe_ids(scene, view.instance[k], view.part[k]))
}

/// Describes the dominant thing in the window `[u0, u0 + width) x [v0, v0 + height)`
/// (clipped to the image): the most frequent instance; a non-main part of it when that part
/// alone covers at least half of the window, else the whole object. `fraction` is the
/// share of the window's pixels covered by what is described.
pub fn describe_window(
    scene: &SceneGt,
    view: &ViewGt,
    u0: u32,
    v0: u32,
    width: u32,
    height: u32,
) -> Result<Description, SynthError> {
    let (w, h) = (view.width(), view.height());
    let (u1, v1) = (
        u0.saturating_add(width).min(w),
        v0.saturating_add(height).min(h),
    );
    if u0 >= u1 || v0 >= v1 {
        return Err(SynthError::OutOfImage {
            u: u0,
            v: v0,
            width: w,
            height: h,
        });
    }
    let mut counts: std::collections::BTreeMap<(u16, u16), usize> = Default::default();
    for v in v0..v1 {
        for u in u0..u1 {
            let k = (v * w + u) as usize;
            *counts.entry((view.instance[k], view.part[k])).or_default() += 1;
        }
    }
    let total = ((u1 - u0) * (v1 - v0)) as usize;
    let mut per_instance: std::collections::BTreeMap<u16, usize> = Default::default();
    for (&(i, _), &c) in &counts {
        *per_instance.entry(i).or_default() += c;
    }
    // Most pixels; ties go to the lower id (BTreeMap order, first maximum wins).
    let (instance, n_inst) =
        per_instance.iter().fold(
            (0u16, 0usize),
            |best, (&i, &c)| if c > best.1 { (i, c) } else { best },
        );
    let (part, n_part) = counts.iter().filter(|((i, _), _)| *i == instance).fold(
        (0u16, 0usize),
        |best, (&(_, p), &c)| {
            if c > best.1 {
                (p, c)
            } else {
                best
            }
        },
    );
    let is_minor_part = scene
        .object(instance)
        .and_then(|o| o.parts.iter().find(|p| p.id == part))
        .is_some_and(|p| !p.main);
    let mut d = if is_minor_part && 2 * n_part >= total {
        let mut d = describe_ids(scene, instance, part);
        d.fraction = n_part as f32 / total as f32;
        d
    } else {
        let main = scene
            .object(instance)
            .and_then(|o| o.parts.iter().find(|p| p.main))
            .map_or(part, |p| p.id);
        let mut d = describe_ids(scene, instance, main);
        d.fraction = n_inst as f32 / total as f32;
        d
    };
    if d.target == Target::Background {
        d.part_id = 0;
    }
    Ok(d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn articles() {
        assert_eq!(with_article("orange mug"), "an orange mug");
        assert_eq!(with_article("red mug"), "a red mug");
        assert_eq!(with_article("white object"), "a white object");
    }
}
